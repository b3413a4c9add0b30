"""A plain `pip install` of the wheel works: its packages, recipes and marker files."""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
import zipfile

import pytest

from conftest import ROOT


def test_every_package_is_listed_in_pyproject():
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "sogt").rglob("__init__.py")}
    assert listed == found | {"sogt.scenes"}
    assert (ROOT / "sogt" / "py.typed").exists()


@pytest.mark.slow
def test_the_wheel_renders_from_another_folder(tmp_path):
    """Build the wheel, install it in a fresh virtual environment (its dependencies come from
    this interpreter's site-packages, so nothing is downloaded) and render one image with the
    default recipe from a folder outside the checkout."""
    wheels, venv, work = tmp_path / "wheels", tmp_path / "venv", tmp_path / "elsewhere"
    work.mkdir()
    subprocess.run([sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "--no-build-isolation", "-q",
                    "-w", str(wheels)], check=True, capture_output=True)
    wheel = next(wheels.glob("sogt-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    assert {"sogt/scenes/bop.toml", "sogt/scenes/lm_upright.toml", "sogt/py.typed"} <= set(names)
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], check=True)
    pip = subprocess.run([str(venv / "bin" / "pip"), "install", "--no-index", "-q", str(wheel)],
                         capture_output=True, text=True)
    assert pip.returncode == 0, pip.stderr[-2000:]
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    where = subprocess.run([str(venv / "bin" / "python"), "-c", "import sogt; print(sogt.__file__)"], cwd=work,
                           env=env, capture_output=True, text=True, check=True).stdout
    assert where.startswith(str(venv)), where  # the wheel's copy, not the checkout
    run = subprocess.run([str(venv / "bin" / "sogt"), "render", "--objects", "demo", "--n", "1", "--spp", "1",
                          "--out", "out"], cwd=work, env=env, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr[-2000:]
    assert len(list((work / "out" / "train_pbr" / "000000" / "rgb").glob("*.jpg"))) == 1
