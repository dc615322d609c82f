"""The package is typed (py.typed ships) and linted: mypy finds no error in src/servo_rt, ruff
none in the code (pyproject.toml [tool.ruff])."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "servo_rt"


@pytest.mark.slow
def test_mypy_finds_no_error_in_the_package(tmp_path: Path) -> None:
    pytest.importorskip("mypy", reason="mypy is in the dev extra")
    r = subprocess.run([sys.executable, "-m", "mypy", "--cache-dir", str(tmp_path / "cache"),
                        str(SRC)], capture_output=True, text=True, timeout=600, check=False)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]


def test_ruff_finds_nothing_in_the_code() -> None:
    pytest.importorskip("ruff", reason="ruff is in the dev extra")
    root = SRC.parents[1]
    r = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", "src", "tests",
                        "hil", "bench"], cwd=root, capture_output=True, text=True, timeout=300,
                       check=False)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
