from __future__ import annotations

import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest


@pytest.fixture
def sockdir() -> Iterator[Path]:
    """A short directory for Unix sockets (paths are limited to 107 bytes)."""
    d = Path(tempfile.mkdtemp(prefix="srt-", dir="/tmp"))
    yield d
    shutil.rmtree(d, ignore_errors=True)
