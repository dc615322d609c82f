"""The fault injector's engine and schedule without a network: frames fed to
:class:`servo_rt.bus.inject.Injector` as python-can's udp_multicast datagrams, the sends
captured, time from a fake clock. References: python-can's own unpack_message (a changed
frame must still be a frame python-can accepts), the binomial law of the drop rate."""
from __future__ import annotations

import math
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from can.interfaces.udp_multicast.utils import unpack_message
from hypothesis import given, settings
from hypothesis import strategies as st

from servo_rt.bus.inject import Endpoint, Injector, pack_frame
from servo_rt.bus.schedule import Schedule
from servo_rt.canopen import frames as f
from servo_rt.errors import InputError
from tests.e2e.daemon_helpers import SERVO_RT

DAEMON, DRIVE = Endpoint("239.74.163.2", 1001), Endpoint("239.74.163.2", 1002)


class FakeTx:
    def __init__(self) -> None:
        self.sent: list[tuple[str, int, bytes]] = []     # (direction, COB-ID, data)

    def sendto(self, raw: bytes, dest: tuple[str, int]) -> None:
        m = unpack_message(raw, check=True)
        self.sent.append(("down" if dest[1] == DRIVE.port else "up", m.arbitration_id,
                          bytes(m.data)))


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def injector(doc: dict[str, Any]) -> tuple[Injector, FakeTx, Clock]:
    clock = Clock()
    inj = Injector(Schedule.from_mapping({"period_s": 0.002, **doc}), DAEMON, DRIVE, clock)
    tx = FakeTx()
    inj._tx = tx    # type: ignore[assignment]
    return inj, tx, clock


def feed(inj: Injector, direction: str, cob: int, data: bytes = b"") -> None:
    inj._frame(direction, pack_frame(cob, data, 0.0), None)


def cycle(inj: Injector, k: int) -> None:
    """One bus cycle: SYNC (counter) down, TPDO1 + TPDO2 up, RPDO1 down."""
    feed(inj, "down", f.COB_SYNC, bytes([k % 240 + 1]))
    feed(inj, "up", 0x181, k.to_bytes(2, "little") + bytes(4))
    feed(inj, "up", 0x281, k.to_bytes(2, "little") + bytes(6))
    feed(inj, "down", 0x201, bytes(4))


def test_forwards_everything_unchanged_without_rules() -> None:
    inj, tx, _ = injector({})
    for k in range(50):
        cycle(inj, k)
    assert len(tx.sent) == 200 and inj.forwarded == {"up": 100, "down": 100}
    assert [c for d, c, _ in tx.sent[:4]] == [0x080, 0x181, 0x281, 0x201]
    assert inj.syncs == 50 and inj.epoch_sync == 0


@settings(max_examples=15, deadline=None)
@given(rate=st.floats(0.005, 0.5), seed=st.integers(0, 2**31))
def test_drop_rate_is_binomial_and_only_the_matched_frames(rate: float, seed: int) -> None:
    n = 4000
    inj, tx, _ = injector({"seed": seed, "rule": [{"name": "loss", "action": "drop",
                                                   "rate": rate, "direction": "up",
                                                   "function": "tpdo1"}]})
    for k in range(n):
        cycle(inj, k)
    c = inj.rule_counts["loss"]
    assert c.matched == n and c.dropped + c.passed == n
    sigma = math.sqrt(n * rate * (1 - rate))
    assert abs(c.dropped - n * rate) <= 5 * sigma + 1
    kept = {int.from_bytes(d[:2], "little") for _, cob, d in tx.sent if cob == 0x181}
    assert len(kept) == n - c.dropped
    assert sorted(set(range(n)) - kept) == c.actions_at      # the SYNC index of each drop
    assert sum(1 for _, cob, _ in tx.sent if cob != 0x181) == 3 * n


def test_drop_bursts_are_runs_of_burst_frames() -> None:
    inj, _, _ = injector({"seed": 5, "rule": [{"name": "b", "action": "drop", "rate": 0.02,
                                                "burst": 4, "function": "tpdo1"}]})
    for k in range(5000):
        cycle(inj, k)
    lost = np.array(inj.rule_counts["b"].actions_at)
    runs = np.split(lost, np.flatnonzero(np.diff(lost) != 1) + 1)
    assert len(runs) >= 10
    assert all(len(r) % 4 == 0 for r in runs[:-1])          # back-to-back bursts merge


def test_windows_in_syncs_seconds_and_frames() -> None:
    inj, _, clock = injector({"rule": [
        {"name": "s", "action": "drop", "function": "tpdo1", "syncs": [10, 20]},
        {"name": "t", "action": "drop", "function": "tpdo2", "seconds": [0.1, 0.2]},
        {"name": "n", "action": "drop", "function": "rpdo1", "frames": [3, 9], "every": 3}]})
    for k in range(200):
        clock.t = 100.0 + k * 0.002
        cycle(inj, k)
    assert inj.rule_counts["s"].actions_at == list(range(10, 20))
    assert inj.rule_counts["t"].actions_at == [k for k in range(200)
                                               if 0.1 <= (100.0 + k * 0.002) - 100.0 < 0.2]
    assert inj.rule_counts["n"].actions_at == [3, 6]


def test_delay_duplicate_reorder() -> None:
    inj, tx, clock = injector({"rule": [
        {"name": "late", "action": "delay", "periods": 2.5, "function": "tpdo2",
         "syncs": [1, 2]},
        {"name": "dup", "action": "duplicate", "copies": 2, "function": "tpdo1",
         "syncs": [2, 3]},
        {"name": "swap", "action": "reorder", "function": "tpdo1", "syncs": [3, 4]}]})
    for k in range(6):
        clock.t = 100.0 + k * 0.002
        inj._due_delayed(clock.t)
        cycle(inj, k)
    order = [(c, d[:2]) for _, c, d in tx.sent if c in (0x181, 0x281)]
    tp1 = [int.from_bytes(d, "little") for c, d in order if c == 0x181]
    assert tp1 == [0, 1, 2, 2, 2, 3, 4, 5]                    # SYNC 2's answer three times
    i3 = order.index((0x181, (3).to_bytes(2, "little")))
    assert order[i3 - 1][0] == 0x281                          # after SYNC 3's TPDO2
    # SYNC 1's TPDO2, due 2.5 periods later, goes out at the first look after that: just
    # before SYNC 4 (counter 5)
    assert inj.rule_counts["late"].delayed == 1
    i_late = next(i for i, (_, c, d) in enumerate(tx.sent)
                  if c == 0x281 and d[:2] == (1).to_bytes(2, "little"))
    assert tx.sent[i_late + 1][1:] == (0x080, bytes([5]))


@pytest.mark.parametrize(("kind", "cob", "data", "want_cob", "want_data"), [
    ("length", 0x181, bytes(range(6)), 0x181, bytes(range(5))),
    ("cob_id", 0x181, bytes(6), 0x182, bytes(6)),
    ("sdo", 0x581, bytes([0x43, 0, 0x10, 0, 1, 2, 3, 4]), 0x581,
     bytes([0xE0, 0, 0x10, 0, 1, 2, 3, 4])),
    ("sync_counter", 0x080, bytes([235]), 0x080, bytes([5])),     # 235 + 10 wraps at 240
])
def test_corruptions_stay_valid_frames(kind: str, cob: int, data: bytes, want_cob: int,
                                       want_data: bytes) -> None:
    inj, tx, _ = injector({"arm": "start", "rule": [
        {"name": "c", "action": "corrupt", "corrupt": kind, "frames": [0, 1]}]})
    feed(inj, "up", cob, data)
    feed(inj, "up", cob, data)
    assert tx.sent[0][1:] == (want_cob, want_data)        # decoded by python-can, check=True
    assert tx.sent[1][1:] == (cob, data)
    assert inj.rule_counts["c"].corrupted == 1


def test_emcy_storm_rate_and_nmt_reset() -> None:
    inj, tx, clock = injector({"inject": [
        {"name": "storm", "kind": "emcy", "node": 3, "code": 0x5000, "at_sync": 2,
         "rate_hz": 1000.0, "count": 50},
        {"name": "reset", "kind": "nmt_reset", "node": 3, "at_s": 0.01}]})
    for k in range(100):
        clock.t = 100.0 + k * 0.001
        feed(inj, "down", f.COB_SYNC)
        inj._due_injections(clock.t)
    emcy = [d for direction, c, d in tx.sent if c == 0x83]
    assert len(emcy) == 50 and inj.inj_counts["storm"].first_sync == 2
    assert inj.inj_counts["storm"].last_sync == 2 + 49          # one per ms = one per SYNC
    assert f.decode_emcy(emcy[0]).error_code == 0x5000
    resets = [(direction, d) for direction, c, d in tx.sent if c == 0]
    assert resets == [("down", f.encode_nmt(f.NmtCommand.RESET_NODE, 3))]


# ------------------------------------------------------------------------------ bad schedules
BAD: list[tuple[str, str]] = [
    ("perod_s = 0.002", "perod_s: unknown key; did you mean 'period_s'?"),
    ("period_s = -1", "period_s: -1 is not in"),
    ('arm = "sygnal"', "did you mean 'signal'?"),
    ('[[rule]]\nname = "x"\naction = "dorp"', "rule[0] (x).action: 'dorp' is not one of"),
    ('[[rule]]\naction = "drop"\nrat = 0.1', "rule[0].rat: unknown key; did you mean 'rate'?"),
    ('[[rule]]\naction = "drop"\nrate = 1.5', "rule[0] (rule0).rate: 1.5 is not in 0..1"),
    ('[[rule]]\naction = "drop"\nfunction = "tpdo9"', "'tpdo9' is not one of"),
    ('[[rule]]\naction = "drop"\nsyncs = [5, 2]', "syncs: expected [from, to)"),
    ('[[rule]]\nname = "y"', "rule[0] (y).action: missing"),
    ('[[rule]]\naction = "corrupt"\ncorrupt = "lenght"', "did you mean 'length'?"),
    ('[[rule]]\naction = "drop"\ncorrupt = "length"', "only for action = 'corrupt'"),
    ('[[inject]]\nkind = "emcy"', "inject[0] (inject0).at_sync: give exactly one"),
    ('[[inject]]\nkind = "emcee"\nat_s = 1', "did you mean 'emcy'?"),
    ('[[inject]]\nkind = "frame"\nat_s = 1\ncob_id = 5\ndata = "zz"', "data: expected up to 8"),
    ('[[rule]]\nname = "a"\naction = "drop"\n[[inject]]\nname = "a"\nkind = "sync"\nat_s = 1',
     "name 'a' is used twice"),
    ("period_s = ", "not valid TOML"),
]


@pytest.mark.parametrize(("text", "message"), BAD)
def test_bad_schedules_name_file_rule_and_key(tmp_path: Path, text: str, message: str) -> None:
    p = tmp_path / "faults.toml"
    p.write_text(text + "\n")
    with pytest.raises(InputError) as exc:
        Schedule.load(p)
    assert str(exc.value).startswith(str(p)) and message in str(exc.value), str(exc.value)


@pytest.mark.parametrize(("args", "message"), [
    (["--schedule", "missing.toml"], "missing.toml: cannot read"),
    (["--daemon-side", "239.74.163.2"], "--daemon-side: '239.74.163.2': expected GROUP:PORT"),
    (["--drive-side", "10.0.0.1:5"], "--drive-side: 10.0.0.1 is not a multicast group"),
    (["--drive-side", "239.74.163.2:1"], "two UDP ports"),
    (["--summary", "/nonexistent/x.json"], "--summary"),
])
def test_cli_bad_arguments_are_one_line(tmp_path: Path, args: list[str], message: str) -> None:
    sched = tmp_path / "ok.toml"
    sched.write_text("period_s = 0.002\n")
    base = {"--schedule": str(sched), "--daemon-side": "239.74.163.2:1",
            "--drive-side": "239.74.163.2:2"}
    base.update(dict(zip(args[::2], args[1::2])))
    argv = [SERVO_RT, "inject", *[x for kv in base.items() for x in kv]]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=60, cwd=tmp_path,
                       check=False)
    assert r.returncode == 2, r
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in r.stderr, r.stderr


def test_the_shipped_example_schedule_loads() -> None:
    from importlib.resources import files

    s = Schedule.load(str(files("servo_rt.data") / "faults-example.toml"))
    assert [r.name for r in s.rules] == ["tpdo1-loss", "silence", "late-rpdo"]
    assert [(j.kind, j.towards) for j in s.injections] == [("emcy", "up"),
                                                           ("nmt_reset", "down")]
