"""``servo-rt <command>`` imports only that command's module: ``ctl`` (called by scripts in
loops, and by the VM tests in an emulated guest) starts without numpy, python-can or the C
core; ``--help`` and an unknown command still see every command."""
from __future__ import annotations

import json
import subprocess
import sys

PROBE = """
import json, sys
from servo_rt.cli.main import main
rc = main(sys.argv[1:])
print(json.dumps({"rc": rc, "heavy": sorted(m for m in ("numpy", "can", "servo_rt.core", "scipy")
                                            if m in sys.modules)}))
"""


def _probe(*args: str) -> tuple[dict, str]:
    r = subprocess.run([sys.executable, "-c", PROBE, *args], capture_output=True, text=True,
                       timeout=120, check=False)
    return json.loads(r.stdout.strip().splitlines()[-1]), r.stderr


def test_ctl_imports_nothing_heavy(tmp_path) -> None:  # type: ignore[no-untyped-def]
    out, err = _probe("ctl", "--socket", str(tmp_path / "none.sock"), "ping")
    assert out == {"rc": 1, "heavy": []}
    assert "cannot connect to" in err and "none.sock" in err


def test_an_unknown_command_lists_every_command() -> None:
    out, err = _probe("bogus")
    assert out["rc"] == 2
    for name in ("bench", "ctl", "demo", "drive", "plant", "run", "tune"):
        assert f"'{name}'" in err
