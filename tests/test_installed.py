"""The installed package, as a user gets it: the wheel built from this tree, installed
with its core dependencies only (no torch) into a fresh virtual environment, and run
from a directory outside the repository (``tests/installed/check_installed.py``).

One run with a data file deliberately removed from the installation shows that the tier
catches a missing file. Needs PyPI (or pip's cache) for the core dependencies.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
CHECKS = ROOT / "tests" / "installed" / "check_installed.py"
PAPER_SOLUTION = "baselines/data/paper_solution.json"

pytestmark = pytest.mark.slow


def _run(cmd: list[str], cwd: Path, timeout: float = 900) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    return subprocess.run(
        cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout, check=False
    )


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # Built from a copy of the tracked files, as from a fresh clone: nothing untracked
    # gets in, and the build leaves no build/ or egg-info behind in the tree.
    tree = tmp_path_factory.mktemp("tree")
    files = subprocess.run(
        ["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True
    ).stdout.decode().split("\0")
    for name in filter(None, files):
        if (ROOT / name).is_file():
            (tree / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, tree / name)
    out = tmp_path_factory.mktemp("dist")
    done = _run([sys.executable, "-m", "build", "--wheel", "--outdir", str(out), str(tree)], out)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    (found,) = out.glob("cmg_gym-*.whl")
    return found


@pytest.fixture(scope="module")
def installed(wheel: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh venv with the wheel and its core dependencies; returns its python."""
    where = tmp_path_factory.mktemp("venv")
    venv.create(where, with_pip=True, clear=True)
    python = where / "bin" / "python"
    start = time.perf_counter()
    done = _run([str(python), "-m", "pip", "install", "-q", str(wheel)], where)
    assert done.returncode == 0, done.stderr[-3000:]
    print(f"wheel + core dependencies installed in {time.perf_counter() - start:.0f} s")
    return python


def test_the_wheel_holds_every_data_file(wheel: Path) -> None:
    names = set(zipfile.ZipFile(wheel).namelist())
    tracked = subprocess.run(
        ["git", "ls-files", "baselines/data", "training/configs", "training/pretrained"],
        cwd=ROOT, capture_output=True, text=True, check=True,
    ).stdout.split()  # fmt: skip
    assert tracked, "git lists no data files"
    missing = [f for f in tracked if f not in names]
    assert not missing, f"not in the wheel: {missing}"


def test_installed_package_works_outside_the_repo(
    installed: Path, tmp_path_factory: pytest.TempPathFactory
) -> None:
    outside = tmp_path_factory.mktemp("elsewhere")
    done = _run([str(installed), str(CHECKS)], outside)
    assert done.returncode == 0, done.stdout + done.stderr[-3000:]
    for check in ("torch absent", "gym.make", "reference on the paper slew", "cmg-gym"):
        assert check in done.stdout, done.stdout


def test_a_missing_data_file_is_caught(
    installed: Path, tmp_path_factory: pytest.TempPathFactory
) -> None:
    # Last in this module: it breaks the installation the other tests used.
    site = _run(
        [str(installed), "-c", "import baselines, pathlib; print(pathlib.Path(baselines.__file__).parent.parent)"],
        tmp_path_factory.mktemp("where"),
    ).stdout.strip()  # fmt: skip
    (Path(site) / PAPER_SOLUTION).unlink()
    done = _run([str(installed), str(CHECKS), "reference"], tmp_path_factory.mktemp("broken"))
    assert done.returncode == 1, done.stdout + done.stderr
    assert "FAILED reference" in done.stdout and "paper_solution.json" in done.stdout, done.stdout
