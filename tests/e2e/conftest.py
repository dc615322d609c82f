"""Make hil/ (a folder of scripts, not a package) importable for the end-to-end VM tests."""

from __future__ import annotations

import sys
from pathlib import Path

HIL_DIR = Path(__file__).resolve().parents[2] / "hil"
if str(HIL_DIR) not in sys.path:
    sys.path.insert(0, str(HIL_DIR))
