"""Guest of tests/tune/test_tune_can.py, run inside the test's network namespace: the daemon
of ``--config`` in this process (servo_rt.tune.can.session), then one probe phase per limit
(a 20 rad septic move in 1.5 s with a 0.02 N*m excitation step after 0.75 s, as the offline
test), each under a budget it must break; after each stop the axis goes back to the working
position. Writes JSON: per limit, the LimitHit, the record and the telemetry rows of the stop
tick and the 40 ticks after it."""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from servo_rt.tune.can import session
from servo_rt.tune.config import TuneConfig
from servo_rt.tune.excite import (
    POSITION_WINDOW,
    TORQUE_BUDGET,
    VELOCITY_BUDGET,
    Limits,
    Phase,
    rest_to_rest,
)
from servo_rt.tune.phases import hold_loop

AFTER = 40       # ticks after the stop kept


def probe(src: Any, limit: str) -> dict[str, Any]:
    c = src.position()
    lim = {POSITION_WINDOW: Limits(c, 5.0, 1e9, 1e9),
           VELOCITY_BUDGET: Limits(c, 1e9, 8.0, 1e9),
           TORQUE_BUDGET: Limits(c, 1e9, 1e9, 0.01)}[limit]
    n = 4000
    exc = np.where(np.arange(n) > 1500, 0.02, 0.0)
    t0 = src.time
    rec = src.run(Phase(f"probe {limit}", t0, n, rest_to_rest(t0, c, c + 20.0, 1.5), exc,
                        loop=hold_loop(src.cfg)), lim)
    hit = rec.hit
    k_hit = round(rec.t[-1] / src.dt)
    time.sleep(0.2)
    rows = src._rows(k_hit, k_hit + AFTER)
    out: dict[str, Any] = {
        "limits": {"center": lim.center, "window": lim.window, "velocity": lim.velocity,
                   "torque": lim.torque},
        "hit": None if hit is None else {"limit": hit.limit, "tick": hit.tick,
                                         "value": hit.value, "bound": hit.bound,
                                         "message": hit.message()},
        "record": {k: getattr(rec, k).tolist() for k in ("t", "q", "v", "tau", "r", "q_ref")},
        "after": {k: rows[k].tolist() for k in ("index", "meas", "ref_q", "ref_v", "tau",
                                                 "tau_exc", "torque_permille", "exc_state")},
        "rated_torque": src.rated_torque,
    }
    src.restore_loop()
    back = src.return_to(c, Limits(c, 1e9, 1e9, 1e9))
    out["back_hit"] = None if back.hit is None else back.hit.message()
    out["back_error"] = abs(src.measured() - c)
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", required=True)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    res: dict[str, Any] = {}
    with session(args.config, None, TuneConfig(), boot_timeout=30.0,
                 progress=lambda m: print(m, file=sys.stderr, flush=True)) as src:
        for limit in (POSITION_WINDOW, VELOCITY_BUDGET, TORQUE_BUDGET):
            res[limit] = probe(src, limit)
    args.out.write_text(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
