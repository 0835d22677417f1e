"""shoal.sweep gives sweep.csv's rows, as the CLI writes them."""

import csv
import subprocess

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
