"""The latency ``servo-rt inject`` adds to a frame, beside the same frame received directly,
in one private network namespace created here (needs root).

A sender puts a bus cycle's frames (SYNC, RPDO1, then three TPDO-sized frames: 5 frames per
cycle as the fault scenarios' loop does) on the daemon side every PERIOD; one receiver on the
daemon side gets them directly (the baseline: loopback multicast), one on the drive side gets
them through the injector (empty schedule: forward only). Latency = the receiving socket's
kernel time stamp (SO_TIMESTAMPNS) minus the send time; what the bridge adds is the drive
side's minus the daemon side's, frame by frame.

    .venv/bin/python -m pytest bench/test_inject_latency.py -s
"""
from __future__ import annotations

import json
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "hil"))
from netns import NetNamespace, netns_available

from servo_rt.bus.inject import Endpoint, open_receiver, open_sender, pack_frame

_ok, _why = netns_available()
pytestmark = [pytest.mark.netns, pytest.mark.skipif(not _ok, reason=_why)]

GROUP = "239.74.163.2"
A, B = 43223, 43224                    # daemon side, drive side (not the scenarios' ports)
SERVO_RT = str(Path(sys.executable).with_name("servo-rt"))
FRAMES = (0x080, 0x201, 0x181, 0x281, 0x381)


def _receive(sock: socket.socket, out: dict[int, float], stop: threading.Event) -> None:
    sock.setblocking(True)
    sock.settimeout(0.1)
    anc = socket.CMSG_SPACE(16)
    while not stop.is_set():
        try:
            raw, ancdata, _, _ = sock.recvmsg(256, anc)
        except TimeoutError:
            continue
        for level, kind, data in ancdata:
            if level == socket.SOL_SOCKET:
                sec, ns = struct.unpack("@ll", data[:16])
                seq = struct.unpack_from("<I", raw, raw.index(b"\xc4\x08") + 2)[0]
                out[seq] = sec + ns * 1e-9


@pytest.mark.parametrize("period", [0.002, 0.001])
def test_inject_forwarding_latency(tmp_path: Path, period: float, report) -> None:  # type: ignore[no-untyped-def]
    cycles = round(3.0 / period)
    sched = tmp_path / "none.toml"
    sched.write_text(f"period_s = {period}\n")
    summary = tmp_path / "inject.json"
    with NetNamespace() as ns:
        log = open(tmp_path / "inject.out", "wb")  # noqa: SIM115
        inj = ns.popen([SERVO_RT, "inject", "--schedule", str(sched), "--daemon-side",
                        f"{GROUP}:{A}", "--drive-side", f"{GROUP}:{B}", "--summary",
                        str(summary), "--rt-priority", "60"], stdout=log,
                       stderr=subprocess.STDOUT)
        end = time.monotonic() + 30
        while b"ready" not in (tmp_path / "inject.out").read_bytes():
            assert inj.poll() is None and time.monotonic() < end
            time.sleep(0.02)
        with ns.inside():
            direct, bridged = open_receiver(Endpoint(GROUP, A)), open_receiver(Endpoint(GROUP, B))
            tx = open_sender()
        got_a: dict[int, float] = {}
        got_b: dict[int, float] = {}
        stop = threading.Event()
        threads = [threading.Thread(target=_receive, args=(s, d, stop), daemon=True)
                   for s, d in ((direct, got_a), (bridged, got_b))]
        for t in threads:
            t.start()
        sent: dict[int, float] = {}
        seq = 0
        t_next = time.monotonic()
        for _ in range(cycles):
            for cob in FRAMES:
                seq += 1
                raw = pack_frame(cob, struct.pack("<I", seq) + bytes(4), 0.0)
                sent[seq] = time.time()
                tx.sendto(raw, (GROUP, A))
            t_next += period
            time.sleep(max(0.0, t_next - time.monotonic()))
        time.sleep(0.3)
        stop.set()
        for t in threads:
            t.join(2)
        inj.send_signal(signal.SIGTERM)
        assert inj.wait(20) == 0
        ns.forget(inj)
        log.close()
        for s in (direct, bridged, tx):
            s.close()
    both = sorted(set(got_a) & set(got_b))
    lat_a = np.array([got_a[k] - sent[k] for k in both]) * 1e6
    lat_b = np.array([got_b[k] - sent[k] for k in both]) * 1e6
    added = lat_b - lat_a
    own = json.loads(summary.read_text())
    lost = len(sent) - len(set(got_b))

    def q(x: np.ndarray, p: float) -> float:
        return float(np.percentile(x, p))

    report(f"inject latency {period * 1e3:g} ms ({len(FRAMES)} frames/cycle)", [
        ("frames", float(len(sent)), ""),
        ("direct p50", q(lat_a, 50), "us"), ("direct p99", q(lat_a, 99), "us"),
        ("through inject p50", q(lat_b, 50), "us"), ("through inject p99", q(lat_b, 99), "us"),
        ("added p50", q(added, 50), "us"), ("added p99", q(added, 99), "us"),
        ("added max", float(added.max()), "us"),
        ("lost in the bridge", float(lost), "frames"),
        ("inject's own p50 (rx stamp -> sent)", own["latency_s"]["p50"] * 1e6, "us"),
    ], notes="added = through inject - direct, frame by frame, same run")
    assert len(both) >= 0.99 * len(sent)
    assert own["forwarded"]["down"] == len(sent)     # the bridge forwarded every frame
