"""shoal.sweep gives sweep.csv's rows, as the CLI writes them."""

import csv
import json
import os
import pickle
import shutil
import subprocess
from concurrent.futures import ProcessPoolExecutor

import pytest

import shoal
from conftest import ROOT


def rows_of(path):
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(f)]


def test_a_sweep_gives_the_cli_rows(supervisor, tmp_path):
    cli_out = tmp_path / "cli"
    subprocess.run(
        [str(supervisor), "sweep", "sweeps/smoke.toml", "--out", str(cli_out), "-j", "2", "--quiet"],
        cwd=ROOT,
        check=True,
    )
    rows = shoal.sweep(ROOT / "sweeps/smoke.toml", out=tmp_path / "py", jobs=2, as_frame=False)
    assert len(rows) == 8
    mine = [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]
    assert mine == rows_of(cli_out / "sweep.csv")
    assert (tmp_path / "py" / "report.md").is_file()


def test_a_sweep_is_a_dataframe_with_pandas(tmp_path):
    pytest.importorskip("pandas", reason="pandas is installed by the README's test command")
    f = shoal.sweep(ROOT / "sweeps/smoke.toml", out=tmp_path / "py", jobs=2)
    assert len(f) == 8 and "final_state_sha256" in f.columns


def test_a_bad_sweep_file_is_refused_naming_the_key(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('topology = "ring:5"\n[axes]\n"controller.gama" = [1.0]\n')
    with pytest.raises(shoal.InputError, match="gama"):
        shoal.sweep(bad, out=tmp_path / "out")
    with pytest.raises(shoal.InputError, match="no/such.toml"):
        shoal.sweep(tmp_path / "no/such.toml")


def test_a_sweep_through_a_process_pool_gives_the_cli_rows(supervisor, tmp_path):
    cli_out = tmp_path / "cli"
    subprocess.run(
        [str(supervisor), "sweep", "sweeps/smoke.toml", "--out", str(cli_out), "-j", "2", "--quiet"],
        cwd=ROOT,
        check=True,
    )
    with ProcessPoolExecutor(2) as pool:
        rows = shoal.sweep(
            ROOT / "sweeps/smoke.toml", out=tmp_path / "pool", executor=pool, as_frame=False
        )
    mine = [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]
    assert mine == rows_of(cli_out / "sweep.csv")
    assert (tmp_path / "pool" / "report.md").is_file()
    assert (tmp_path / "pool" / "figures" / "controller_gamma.png").is_file()


class Recording:
    """An executor that runs in this process and records what it was given."""

    def __init__(self):
        self.points = []

    def map(self, fn, points):
        points = list(points)
        self.points.extend(points)
        return [fn(p) for p in points]


def test_points_are_picklable_and_each_call_runs_one(tmp_path):
    ex = Recording()
    rows = shoal.sweep(ROOT / "sweeps/smoke.toml", out=tmp_path / "rec", executor=ex, as_frame=False)
    assert len(rows) == 8 and [p.index for p in ex.points] == list(range(8))
    p = ex.points[3]
    assert pickle.loads(pickle.dumps(p)) == p
    assert os.path.isabs(p.file) and os.path.isabs(p.out)
    # A point whose result is complete is not run again: the same result comes back.
    again = shoal.run_point(p)
    recorded = json.loads((tmp_path / "rec" / "runs" / "0003" / "result.json").read_text())
    assert again == recorded and again["index"] == 3 and again["status"] == "ok"
    # Resuming submits nothing that is complete.
    shutil.rmtree(tmp_path / "rec" / "runs" / "0005")
    ex2 = Recording()
    rows2 = shoal.sweep(
        ROOT / "sweeps/smoke.toml", out=tmp_path / "rec", executor=ex2, resume=True, as_frame=False
    )
    assert [p.index for p in ex2.points] == [5]
    assert [r["final_state_sha256"] for r in rows2] == [r["final_state_sha256"] for r in rows]


def test_executor_options_are_checked(tmp_path):
    with pytest.raises(shoal.InputError, match="jobs= is for a sweep without an executor"):
        shoal.sweep(ROOT / "sweeps/smoke.toml", out=tmp_path / "a", executor=Recording(), jobs=2)
    with pytest.raises(shoal.InputError, match="has no map"):
        shoal.sweep(ROOT / "sweeps/smoke.toml", out=tmp_path / "b", executor=object())
    # A point of one sweep run into another sweep's directory is refused.
    shoal.sweep(ROOT / "sweeps/smoke.toml", out=tmp_path / "c", executor=Recording(), as_frame=False)
    other = tmp_path / "other.toml"
    text = (ROOT / "sweeps/smoke.toml").read_text()
    text = text.replace("duration_s = 5.0", "duration_s = 1.0")
    other.write_text(text.replace('"../topologies/ring.toml"', f'"{ROOT / "topologies/ring.toml"}"'))
    point = shoal.SweepPoint(file=str(other), out=str(tmp_path / "c"), index=0)
    with pytest.raises(shoal.InputError, match="was started with another sweep file"):
        shoal.run_point(point)
