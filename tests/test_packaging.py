"""The wheel is the product: ``pip install .`` must give a ``hil`` that works from any directory.

One test builds the wheel, installs it into a fresh virtual environment and runs ``hil paper``, a
one-second ``hil bench`` and ``hil firmware build`` from a directory outside the checkout; it first
checks that the ``hil`` imported there is the wheel's, not the checkout's. The fresh environment
takes the third-party libraries from the test's own environment (a path entry, not an install:
nothing is downloaded, and the editable install's import hook is not loaded there).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
import tomllib
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _declared_packages() -> set[str]:
    return set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])


def test_every_package_folder_is_declared_for_the_wheel():
    on_disk = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "hil").rglob("__init__.py")}
    declared = {p for p in _declared_packages() if not p.startswith("hil._shipped")}
    assert declared == on_disk


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(out), str(ROOT)],
                   check=True, capture_output=True)
    (whl,) = out.glob("hil-*.whl")
    return whl


def test_the_wheel_carries_what_the_commands_read(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for needed in ("hil/_shipped/protocols/hil.dbc", "hil/_shipped/layouts/foxglove-layout.json",
                   "hil/_shipped/firmware_stub/src/board.c", "hil/_shipped/firmware_stub/include/hal.h",
                   "hil/_shipped/firmware_stub/generated/hil.h", "hil/_shipped/firmware_stub/host/hal_host.c",
                   "hil/_shipped/firmware_stub/f28335/main.c", "hil/_shipped/firmware_stub/src/fault_supervisor.c",
                   "hil/scenario/shipped/bench-default.toml", "hil/scenario/shipped/paper-case1.toml"):
        assert needed in names, needed
    # nothing of the user's: no recordings, no build output
    assert not [n for n in names if n.endswith(".mcap") or "/build/" in n or n.endswith(".so")]


def test_installed_wheel_runs_paper_bench_and_firmware_build_outside_the_checkout(wheel, tmp_path):
    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=False)
    site = Path(sysconfig.get_path("purelib", vars={"base": str(env_dir), "platbase": str(env_dir)}))
    # the libraries of this environment, as a plain path entry after the fresh site-packages
    (site / "deps.pth").write_text(sysconfig.get_path("purelib") + "\n")
    py = env_dir / "bin" / "python"
    subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "-q", str(wheel)], check=True,
                   capture_output=True)
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "CAN_INTERFACE", "CAN_CHANNEL")}
    env["XDG_CACHE_HOME"] = str(tmp_path / "cache")
    hil = [str(env_dir / "bin" / "hil")]

    def run(*args, timeout=600):
        done = subprocess.run(hil + list(args), cwd=work, env=env, capture_output=True, text=True, timeout=timeout)
        assert done.returncode == 0, f"hil {' '.join(args)}: exit {done.returncode}\n{done.stderr[-2000:]}"
        return done.stdout

    where = subprocess.run([str(py), "-c", "import hil; print(hil.__file__)"], cwd=work, env=env, capture_output=True, text=True,
                           check=True).stdout.strip()
    assert Path(where).is_relative_to(site), where

    paper = json.loads(run("paper", "--out", str(work / "paper"), "--json"))
    assert paper["table1"] and (work / "paper" / "report.md").is_file()

    bench = json.loads(run("bench", "--set", "scenario.duration_s=1", "--out-dir", str(work / "rec"), "--json"))
    assert bench["frames"]["received"] == bench["frames"]["expected"] > 0
    assert Path(bench["recording"]).is_file() and Path(bench["recording"]).is_relative_to(work)

    build = json.loads(run("firmware", "build", "--json"))
    lib = Path(build["library"])
    assert lib.is_file() and lib.is_relative_to(tmp_path / "cache"), lib  # never inside site-packages
