"""SYNC -> TPDOs -> RPDO round trip of the simulated drive, with its cyclic path in C
(``servo-rt plant --cycle c``) beside a raw C echo (a C thread that answers each SYNC with one
frame at once: the floor of the transport) and beside the Python drive (``--cycle python``),
in ONE run and one private network namespace created here (needs root), over python-can
udp_multicast.

The master side is the same C loop for all three (srt_dc_master_roundtrip: SYNC at 2 kHz on
absolute deadlines, wait until every expected frame is in, send RPDO1; round trip = RPDO sent
- SYNC sent), so the figures differ only by the peer. The drive is the demo's harmonic-drive
arm (plant-sim.toml), booted with the default PDO mapping, started and walked to Operation
Enabled by the RPDOs; it steps the plant every SYNC. Peers and master run SCHED_FIFO (like
with like); the phases alternate in rounds. Nothing is asserted on time: the figures are
printed (and written as JSON) beside each other.

    .venv/bin/python -m pytest bench/test_drive_roundtrip.py -s
"""
from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

GROUP = "239.74.163.2"
PERIOD_NS = 500_000
TPDOS = (0x181, 0x281, 0x381)
ECHO_COB = 0x181


def _pct(xs: list[int]) -> dict[str, float]:
    s = sorted(xs)
    if not s:
        return {"n": 0, "p50": float("nan"), "p99": float("nan"), "max": float("nan")}
    return {"n": len(s), "p50": s[len(s) // 2] / 1e3,
            "p99": s[min(len(s) - 1, int(0.99 * len(s)))] / 1e3, "max": s[-1] / 1e3}


def _c_socket(bus: Any) -> Any:
    from servo_rt.bus.sockets import bus_socket
    from servo_rt.core.ffi import check, ffi, lib

    sock = bus_socket(bus)
    assert sock.fd is not None and sock.udp is not None, sock.why_not
    dc = ffi.new("srt_drivecycle *")
    check("srt_dc_init", lib.srt_dc_init(dc, sock.fd, 1))
    addr = sock.udp.address_bytes()
    check("srt_dc_set_udp", lib.srt_dc_set_udp(dc, sock.udp.family, ffi.new("uint8_t[]", addr),
                                               len(addr), sock.udp.port))
    return dc


# ------------------------------------------------------------------ inside the namespace
def echo_peer(priority: int) -> int:
    """The raw C echo: the drive cycle's service thread in echo mode (no drive, no plant)."""
    import can

    from servo_rt.core.ffi import check, lib

    bus = can.Bus(interface="udp_multicast", channel=GROUP, fd=False)
    dc = _c_socket(bus)
    dc.echo_cob = ECHO_COB
    stop = []
    signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
    check("srt_dc_start", lib.srt_dc_start(dc, priority))
    lib.srt_dc_send(dc, 0x701, b"\x00", 1)          # "boot-up": ready
    while not stop:
        time.sleep(0.05)
    lib.srt_dc_stop(dc)
    bus.shutdown()
    return 0


def _measure(bus: Any, peer: subprocess.Popen[bytes], cycles: int, expect: tuple[int, ...]
             ) -> dict[str, float]:
    from servo_rt.canopen import frames as f
    from servo_rt.core.ffi import check, ffi, lib

    t0 = time.monotonic()
    while time.monotonic() - t0 < 20:                # wait for the peer's boot-up
        msg = bus.recv(0.5)
        if msg is not None and msg.arbitration_id == 0x701 and bytes(msg.data) == b"\x00":
            break
    else:
        raise RuntimeError("peer did not boot")
    dc = _c_socket(bus)
    lib.srt_dc_send(dc, 0x000, f.encode_nmt(f.NmtCommand.START, 1), 2)
    time.sleep(0.05)
    cws = ffi.new("uint16_t[]", [0x06, 0x07, 0x0F])
    exp = ffi.new("uint32_t[]", list(expect))
    warm = 400
    rtt = ffi.new("int64_t[]", warm + cycles)
    check("srt_dc_master_roundtrip", lib.srt_dc_master_roundtrip(
        dc, warm + cycles, PERIOD_NS, exp, len(expect), 0x201, cws, 3, 4_000_000, rtt))
    xs = [int(rtt[i]) for i in range(warm, warm + cycles)]
    out = _pct([x for x in xs if x >= 0])
    out["incomplete"] = sum(1 for x in xs if x < 0)
    peer.send_signal(signal.SIGTERM)
    peer.wait(10)
    return out


def inside(out: Path, cycles: int, rounds: int, priority: int) -> int:
    import can

    from servo_rt.bus import netns_is_private
    from servo_rt.core.ffi import lib

    assert netns_is_private()
    cfg = Path(__file__).resolve().parent.parent / "src/servo_rt/data/plant-sim.toml"
    plant = [sys.executable, "-m", "servo_rt.cli.main", "plant", "--interface", "udp_multicast",
             "--channel", GROUP, "--config", str(cfg), "--rt-priority", str(priority)]
    peers = {
        "c_drive": (plant + ["--cycle", "c"], TPDOS),
        "raw_c_echo": ([sys.executable, __file__, "--echo", "--priority", str(priority)],
                       (ECHO_COB,)),
        "python_drive": (plant + ["--cycle", "python"], TPDOS),
    }
    if priority and lib.srt_rt_set_fifo(min(99, priority + 10)) != 0:
        print("warning: master not SCHED_FIFO", file=sys.stderr)
    runs: dict[str, list[dict[str, float]]] = {k: [] for k in peers}
    for _ in range(rounds):
        for name, (argv, expect) in peers.items():
            bus = can.Bus(interface="udp_multicast", channel=GROUP, fd=False)
            try:
                peer = subprocess.Popen(argv)
                try:
                    runs[name].append(_measure(bus, peer, cycles, expect))
                finally:
                    if peer.poll() is None:
                        peer.kill()
                        peer.wait(5)
            finally:
                bus.shutdown()
    (out / "drive_roundtrip.json").write_text(json.dumps(
        {"cycles": cycles, "rounds": rounds, "period_us": PERIOD_NS / 1e3, "runs": runs},
        indent=1))
    return 0


# ------------------------------------------------------------------ pytest side
def _summary(runs: list[dict[str, float]]) -> dict[str, float]:
    """Per phase: the median over the rounds of each figure."""
    def med(key: str) -> float:
        xs = sorted(r[key] for r in runs)
        return xs[len(xs) // 2]
    return {k: med(k) for k in ("p50", "p99", "max", "incomplete")}


@pytest.mark.netns
@pytest.mark.slow
def test_drive_roundtrip_c_vs_raw_echo_vs_python(tmp_path: Path) -> None:
    from servo_rt.bus.netns import netns_available, run_in_netns

    why = netns_available()
    if why:
        pytest.skip(why)
    cycles, rounds = 4000, 3
    r = run_in_netns([sys.executable, __file__, "--inside", "--out", str(tmp_path),
                      "--cycles", str(cycles), "--rounds", str(rounds)], timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads((tmp_path / "drive_roundtrip.json").read_text())
    s = {k: _summary(v) for k, v in res["runs"].items()}
    print(f"\nSYNC -> TPDOs -> RPDO over udp_multicast at 2 kHz, {cycles} cycles x {rounds} "
          f"rounds per peer, same run, same C master (median over rounds):")
    print(f"{'peer':40s} {'p50 us':>8s} {'p99 us':>8s} {'max us':>8s} {'incomplete':>10s}")
    labels = {"c_drive": "servo-rt plant --cycle c (3 TPDOs)",
              "raw_c_echo": "raw C echo (1 frame)",
              "python_drive": "servo-rt plant --cycle python (3 TPDOs)"}
    for k, lab in labels.items():
        x = s[k]
        print(f"{lab:40s} {x['p50']:8.1f} {x['p99']:8.1f} {x['max']:8.0f} {x['incomplete']:10.0f}")
    for k in ("c_drive", "python_drive"):
        print(f"{labels[k]}: p50 {s[k]['p50'] / s['raw_c_echo']['p50']:.2f}x, p99 "
              f"{s[k]['p99'] / s['raw_c_echo']['p99']:.2f}x the raw C echo")
    print("per round (p99 us): " + "; ".join(
        f"{k} " + ", ".join(f"{r['p99']:.0f}" for r in v) for k, v in res["runs"].items()))
    assert all(x["n"] > cycles // 2 for v in res["runs"].values() for x in v)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--echo", action="store_true")
    ap.add_argument("--inside", action="store_true")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--cycles", type=int, default=4000)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--priority", type=int, default=70)
    a = ap.parse_args()
    if a.echo:
        return echo_peer(a.priority)
    return inside(a.out, a.cycles, a.rounds, a.priority)


if __name__ == "__main__":
    sys.exit(main())
