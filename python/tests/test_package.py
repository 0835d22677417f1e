"""The package itself: docstrings, stubs, and the wheel (built with maturin, installed in a
fresh virtual environment)."""

import subprocess
import sys
import venv
from pathlib import Path

import pytest

import shoal
import shoal.env
from conftest import ROOT


def test_every_public_name_has_a_docstring():
    for name in shoal.__all__:
        obj = getattr(shoal, name)
        assert obj.__doc__ and len(obj.__doc__) > 20, name
    for name in ["step", "state", "kill", "finish"]:
        assert getattr(shoal.Sim, name).__doc__, name
    assert "backend" in shoal.run.__doc__ and "InputError" in shoal.run.__doc__
    assert shoal.env.FormationEnv.__doc__
    assert issubclass(shoal.InputError, ValueError)


def test_the_package_ships_its_stubs_and_py_typed():
    pkg = Path(shoal.__file__).parent
    assert (pkg / "py.typed").is_file()
    assert (pkg / "_shoal.pyi").is_file()


def test_the_wheel_builds_and_installs_in_a_fresh_venv(tmp_path):
    """The wheel as pip builds it (the README's way: it shares that build's artifacts), tagged
    abi3 and manylinux, installed into a venv of its own, gives the installed package's bits."""
    dist = tmp_path / "dist"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps",
         "-w", str(dist), str(ROOT / "python")],
        check=True,
    )
    wheels = list(dist.glob("shoal-*.whl"))
    assert len(wheels) == 1, wheels
    assert "-cp39-abi3-manylinux_" in wheels[0].name and wheels[0].name.endswith("_x86_64.whl"), wheels
    env = tmp_path / "venv"
    venv.create(env, with_pip=True)
    py = env / "bin" / "python"
    subprocess.run([str(py), "-m", "pip", "install", "-q", str(wheels[0])], check=True)
    out = subprocess.run(
        [str(py), "-c", "import shoal; r = shoal.run(topology='ring:5', duration_s=1); print(r.summary['final_state_sha256'])"],
        check=True,
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert out.stdout.strip() == shoal.run(topology="ring:5", duration_s=1).summary["final_state_sha256"]


def test_the_example_redraws_fig_6_fig_7_and_the_tracking_errors(tmp_path):
    out = tmp_path / "figs"
    subprocess.run(
        [sys.executable, str(ROOT / "examples/paper_figures.py"), "--duration-s", "20", "--out", str(out)],
        check=True,
        capture_output=True,
    )
    for f in ["fig6_formation.png", "fig7_weight_norms.png", "tracking_errors.png"]:
        assert (out / f).stat().st_size > 10_000, f
