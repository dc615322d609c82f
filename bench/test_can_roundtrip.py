"""SYNC -> TPDO -> RPDO round trip at 2 kHz over udp_multicast, beside python-can's plain
send/echo round trip, both in one private network namespace created here (needs root).

Also (no root): the cost of decoding one TPDO through the ``canopen`` library's PDO
callbacks beside servo-rt's pre-compiled struct path -- the measurement behind keeping the
library out of the cyclic path.

    .venv/bin/python -m pytest bench/test_can_roundtrip.py -s
"""
from __future__ import annotations

import argparse
import json
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

GROUP = "239.74.163.2"
PERIOD = 0.0005


def _pct(xs: list[float]) -> dict[str, float]:
    s = sorted(xs)
    if not s:
        return {"n": 0, "p50": float("nan"), "p99": float("nan"), "max": float("nan")}
    return {"n": len(s), "p50": s[len(s) // 2] * 1e6, "p99": s[min(len(s) - 1, int(0.99 * len(s)))] * 1e6,
            "max": s[-1] * 1e6}


def _tick(t_next: float) -> float:
    t_next += PERIOD
    delay = t_next - time.monotonic()
    if delay > 0:
        time.sleep(delay)
        return t_next
    return time.monotonic()


# ------------------------------------------------------------------ inside the namespace
def echo_peer() -> int:
    import can

    bus = can.Bus(interface="udp_multicast", channel=GROUP, fd=False)
    signal.signal(signal.SIGTERM, lambda *a: sys.exit(0))
    reply = can.Message(arbitration_id=0x7E1, data=b"", is_extended_id=False)
    try:
        while True:
            msg = bus.recv(1.0)
            if msg is not None and msg.arbitration_id == 0x7E0:
                reply.data = msg.data
                reply.dlc = len(msg.data)
                bus.send(reply)
    finally:
        bus.shutdown()


def inside(out: Path, cycles: int) -> int:
    import can

    from servo_rt.bus import netns_is_private
    from servo_rt.canopen.master import Master
    from servo_rt.cia402.drive_control import AxisSetup, Cia402Axis, CyclicStateWalker

    assert netns_is_private()
    result: dict[str, object] = {"cycles": cycles, "period_us": PERIOD * 1e6}
    bus = can.Bus(interface="udp_multicast", channel=GROUP, fd=False)
    # 1. baseline: python-can send -> echo process -> receive, paced at 2 kHz
    peer = subprocess.Popen([sys.executable, __file__, "--echo"])
    time.sleep(0.5)
    ping = can.Message(arbitration_id=0x7E0, data=bytearray(4), is_extended_id=False)
    rtt, lost, t_next = [], 0, time.monotonic()
    for i in range(300 + cycles):
        struct.pack_into("<I", ping.data, 0, i)
        t0 = time.monotonic()
        bus.send(ping)
        deadline = t0 + 0.004
        got = False
        while (remaining := deadline - time.monotonic()) > 0:
            msg = bus.recv(remaining)
            if msg is not None and msg.arbitration_id == 0x7E1 and bytes(msg.data) == bytes(ping.data):
                got = True
                break
        if i >= 300:                       # after warm-up
            if got:
                rtt.append(time.monotonic() - t0)
            else:
                lost += 1
        t_next = _tick(t_next)
    peer.send_signal(signal.SIGTERM)
    peer.wait(5)
    result["echo"] = {**_pct(rtt), "lost": lost}
    # 2. CANopen: SYNC -> TPDO1+2(+3) -> RPDO with the simulated drive process
    from servo_rt.drive.config import bare_drive_config_path

    plant = subprocess.Popen([sys.executable, "-m", "servo_rt.cli.main", "plant",
                              "--interface", "udp_multicast", "--channel", GROUP,
                              "--config", str(bare_drive_config_path())])
    try:
        m = Master(bus, 1).open()
        time.sleep(0.5)
        m.reset_and_wait_bootup(timeout=6.0, retries=6)
        axis = Cia402Axis(m, AxisSetup())
        axis.configure()
        axis.start()
        time.sleep(0.05)
        cx = m.start_cyclic()
        walker = CyclicStateWalker()
        tpdo, full, t_next = [], [], time.monotonic()
        for k in range(300 + cycles):
            t0 = time.monotonic()
            cx.send_sync()
            ok = cx.wait(t0 + 0.0045)
            t1 = time.monotonic()
            cw = walker.controlword(cx.feedback.statusword)
            cx.send_rpdo(1, cw, 0)
            t2 = time.monotonic()
            if k >= 300 and ok:
                tpdo.append(t1 - t0)
                full.append(t2 - t0)
            t_next = _tick(t_next)
        m.stop_cyclic()
        result["sync_tpdo"] = _pct(tpdo)
        result["sync_tpdo_rpdo"] = {**_pct(full), "incomplete": cx.stats.incomplete,
                                    "late_tpdos": cx.stats.late_tpdos}
        m.close()
    finally:
        plant.send_signal(signal.SIGTERM)
        plant.wait(10)
        bus.shutdown()
    (out / "roundtrip.json").write_text(json.dumps(result, indent=1))
    return 0


# ------------------------------------------------------------------ pytest side
@pytest.mark.netns
@pytest.mark.slow
def test_can_roundtrip_2khz(tmp_path: Path) -> None:
    from servo_rt.bus.netns import netns_available, run_in_netns

    why = netns_available()
    if why:
        pytest.skip(why)
    cycles = 4000          # 2 s at 2 kHz
    r = run_in_netns([sys.executable, __file__, "--inside", "--out", str(tmp_path),
                      "--cycles", str(cycles)], timeout=180)
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads((tmp_path / "roundtrip.json").read_text())
    rows = [("python-can send -> echo -> recv (baseline)", res["echo"]),
            ("SYNC -> all TPDOs received", res["sync_tpdo"]),
            ("SYNC -> TPDOs -> RPDO sent", res["sync_tpdo_rpdo"])]
    print(f"\nround trip over udp_multicast at {1 / PERIOD:.0f} Hz, {cycles} cycles, same run:")
    print(f"{'':44s} {'n':>6s} {'p50 us':>8s} {'p99 us':>8s} {'max us':>8s}")
    for name, s in rows:
        print(f"{name:44s} {s['n']:6d} {s['p50']:8.0f} {s['p99']:8.0f} {s['max']:8.0f}")
    full = res["sync_tpdo_rpdo"]
    print(f"lost echoes {res['echo']['lost']}, incomplete cycles {full['incomplete']}, "
          f"late TPDOs {full['late_tpdos']}; ratio p50 {full['p50'] / res['echo']['p50']:.2f}x "
          f"of the echo baseline")
    assert res["sync_tpdo"]["n"] > cycles // 2


def test_tpdo_decode_cost_canopen_callbacks_vs_struct() -> None:
    """Decode of TPDO1 (statusword + position): canopen's PdoMap callback path vs ours."""
    import can
    import canopen

    from servo_rt.canopen.master import EDS_PATH, CyclicExchange, Master, default_plan

    bus = can.Bus(interface="virtual", channel="bench-decode")
    try:
        net = canopen.Network(bus)
        node = net.add_node(1, EDS_PATH)
        node.tpdo.read(from_od=True)       # mapping from the EDS, no SDO
        node.tpdo[1].subscribe()
        seen = []
        node.tpdo[1].add_callback(lambda m: seen.append(m["Statusword"].raw))
        data = bytearray(struct.pack("<Hi", 0x1237, 123456))
        master = Master(bus, 1)
        cx = CyclicExchange(master, default_plan())
        msg = can.Message(arbitration_id=0x181, data=data, is_extended_id=False)
        n = 20000

        def timed(fn) -> float:  # type: ignore[no-untyped-def]
            t0 = time.perf_counter_ns()
            for _ in range(n):
                fn()
            return (time.perf_counter_ns() - t0) / n / 1000

        t_lib = timed(lambda: net.notify(0x181, data, 0.0))
        t_ours = timed(lambda: cx._take(msg))
        print(f"\nTPDO decode: canopen notify + PdoMap callback {t_lib:.2f} us, "
              f"servo-rt struct path {t_ours:.2f} us ({t_lib / t_ours:.1f}x)")
        assert cx.feedback.position == 123456 and cx.feedback.statusword == 0x1237
        assert len(seen) == n and seen[-1] == 0x1237     # the library path really decoded
    finally:
        bus.shutdown()


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--echo", action="store_true")
    ap.add_argument("--inside", action="store_true")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--cycles", type=int, default=4000)
    a = ap.parse_args()
    if a.echo:
        return echo_peer()
    return inside(a.out, a.cycles)


if __name__ == "__main__":
    sys.exit(main())
