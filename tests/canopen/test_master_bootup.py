"""NMT reset and boot-up with a drive slower to boot than the master's first wait: the
master resends the reset, and must not return (and configure) while a reset it sent is still
to reboot the drive. A fake drive on python-can's `virtual` bus: each NMT reset it receives
restarts its boot, which ends with a boot-up frame ``boot_s`` later (CiA 301 reset node)."""
from __future__ import annotations

import threading
import time
import uuid

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from servo_rt.canopen import frames as f
from servo_rt.canopen.master import Master, MasterError

NODE = 5


class SlowBootDrive:
    def __init__(self, channel: str, boot_s: float | None) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.boot_s = boot_s
        self.resets: list[float] = []
        self.bootups: list[float] = []
        self._due: float | None = None
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._run, daemon=True)
        self._th.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            if self._due is not None and now >= self._due:
                self._due = None
                self.bootups.append(now)
                self.bus.send(can.Message(arbitration_id=f.COB_HEARTBEAT + NODE, data=b"\x00",
                                          is_extended_id=False))
            m = self.bus.recv(0.002)
            if m is not None and m.arbitration_id == f.COB_NMT and m.data[0] == \
                    f.NmtCommand.RESET_NODE and m.data[1] in (0, NODE):
                self.resets.append(time.monotonic())
                if self.boot_s is not None:
                    self._due = time.monotonic() + self.boot_s      # a reset restarts the boot

    def close(self) -> None:
        self._stop.set()
        self._th.join()
        self.bus.shutdown()


def _boot(boot_s: float | None, timeout: float, retries: int) -> tuple[SlowBootDrive, float]:
    channel = f"bootup-{uuid.uuid4().hex}"
    drive = SlowBootDrive(channel, boot_s)
    bus = can.Bus(interface="virtual", channel=channel)
    m = Master(bus, NODE).open()
    try:
        m.reset_and_wait_bootup(timeout=timeout, retries=retries)
        return drive, time.monotonic()
    except BaseException:
        drive.close()
        raise
    finally:
        m.close()
        bus.shutdown()


@settings(max_examples=6, deadline=None)
@given(boot_s=st.floats(0.06, 0.35))
def test_returns_after_the_last_reboot_of_a_slow_drive(boot_s: float) -> None:
    """First wait 0.05 s: the drive is slower, it gets several resets; when the master returns,
    the drive's last boot-up has come and no reset it sent is still pending."""
    drive, done = _boot(boot_s, timeout=3.0, retries=60)
    try:
        time.sleep(boot_s * 2 + 0.1)               # anything still to come would come by now
        assert len(drive.resets) >= 2              # it did resend
        assert drive.bootups, "no boot-up"
        assert drive.bootups[-1] <= done           # no reboot after the master went on
        assert drive.resets[-1] + boot_s <= done + 0.05
    finally:
        drive.close()


def test_a_fast_drive_gets_one_reset() -> None:
    drive, _ = _boot(0.0, timeout=2.0, retries=4)
    try:
        assert len(drive.resets) == 1 and len(drive.bootups) == 1
    finally:
        drive.close()


def test_no_bootup_names_the_node_and_the_resets() -> None:
    t0 = time.monotonic()
    with pytest.raises(MasterError, match=r"node 5: no boot-up within 0.7 s \(3 NMT resets sent\)"):
        _boot(None, timeout=0.7, retries=7)          # waits 0.1, 0.2, 0.4 (cut to the rest)
    assert time.monotonic() - t0 == pytest.approx(0.7, abs=0.3)


def _reader_threads(m: Master) -> list[threading.Thread]:
    assert m._notifier is not None
    return [t for t in m._notifier._readers if isinstance(t, threading.Thread)]


def test_a_bus_shut_down_under_an_open_master_ends_its_receive_thread() -> None:
    """Every recv on a closed bus raises at once: handled as a dropped frame, the receive
    thread would spin a CPU for the rest of the process (it did, through a CI run)."""
    bus = can.Bus(interface="virtual", channel=f"closed-{uuid.uuid4().hex}")
    m = Master(bus, NODE).open()
    readers = _reader_threads(m)
    bus.shutdown()
    for t in readers:
        t.join(2.0)
    assert not any(t.is_alive() for t in readers)
    m.close()


class BrokenBus(can.BusABC):
    """Open, but every receive fails (an interface gone bad)."""

    def __init__(self) -> None:
        super().__init__(channel="broken")
        self.channel_info = "broken"

    def _recv_internal(self, timeout: float | None) -> tuple[None, bool]:
        raise can.CanOperationError("Network is down")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        pass


def test_nothing_but_receive_errors_ends_the_receive_thread(caplog: pytest.LogCaptureFixture) -> None:
    bus = BrokenBus()
    m = Master(bus, NODE).open()
    readers = _reader_threads(m)
    for t in readers:
        t.join(10.0)
    assert not any(t.is_alive() for t in readers)
    assert m.dropped == Master._Listener.MAX_ERRORS_IN_A_ROW
    assert "receive errors in a row on broken, the last: Network is down" in caplog.text
    m.close()
    bus.shutdown()
