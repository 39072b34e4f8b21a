"""The wheel carries every sub-package and data file (pyproject finds them automatically)."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("robots", "tasks", "controller", "transport", "web")
DATA_SUFFIXES = (".urdf", ".toml", ".json5")


def _tracked_files() -> list[Path]:
    """The repository's files as a fresh clone has them (git's list, else a walk)."""
    try:
        out = subprocess.run(
            ["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True, timeout=30
        ).stdout
        files = [ROOT / line for line in out.splitlines() if line]
    except (OSError, subprocess.CalledProcessError):
        files = [p for p in ROOT.rglob("*") if p.is_file() and ".venv" not in p.parts]
    return [p for p in files if p.is_file()]


@pytest.fixture(scope="module")
def wheel_names(tmp_path_factory: pytest.TempPathFactory) -> set[str]:
    """Build the wheel offline from a copy of the tracked files; the names it holds."""
    src = tmp_path_factory.mktemp("src")
    for path in _tracked_files():
        dest = src / path.relative_to(ROOT)
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(path, dest)
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "--no-index",
            "-q",
            "-w",
            str(out),
            str(src),
        ],
        check=True,
        capture_output=True,
        timeout=300,
    )
    (wheel,) = out.glob("veer-*.whl")
    with zipfile.ZipFile(wheel) as zf:
        return set(zf.namelist())


def _expected(predicate) -> list[str]:
    names = []
    for top in PACKAGES:
        base = ROOT / top
        if not base.is_dir():
            continue
        for path in base.rglob("*"):
            if path.is_file() and "__pycache__" not in path.parts and predicate(path):
                names.append(path.relative_to(ROOT).as_posix())
    return sorted(names)


def test_every_sub_package_is_in_the_wheel(wheel_names: set[str]) -> None:
    inits = _expected(lambda p: p.name == "__init__.py")
    assert len(inits) >= 10  # robots, tasks, controller and their sub-packages at least
    assert [n for n in inits if n not in wheel_names] == []
    modules = _expected(lambda p: p.suffix == ".py")
    assert [n for n in modules if n not in wheel_names] == []


def test_every_data_file_is_in_the_wheel(wheel_names: set[str]) -> None:
    data = _expected(lambda p: p.suffix in DATA_SUFFIXES)
    assert any(n.endswith("ur5.urdf") for n in data)
    assert any(n.endswith("paper-test1.toml") for n in data)
    assert [n for n in data if n not in wheel_names] == []


def test_the_tests_and_benchmarks_stay_out_of_the_wheel(wheel_names: set[str]) -> None:
    assert not any(n.startswith(("tests/", "benchmarks/")) for n in wheel_names)
