"""The telemetry recording survives a crash (issue 13, item 4): a process that records the
servo thread's samples and is SIGKILLed mid-run leaves a journal that load() and `servo-rt
plot` read; at most the last chunk is lost, a partly written record is ignored, and every
row that reached the journal is there, in tick order. A clean save writes the recording from
the journal and removes it."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from servo_rt.daemon.recorder import DTYPE, Recorder, journal_path, load, read_journal
from servo_rt.daemon.servo import sample_dtype
from servo_rt.daemon.state import State
from servo_rt.errors import InputError


def _samples(k0: int, n: int) -> np.ndarray:
    s = np.zeros(n, sample_dtype())
    s["index"] = np.arange(k0, k0 + n)
    s["ref_q"] = s["index"] * 1e-3
    s["meas"] = s["ref_q"] - 1e-6
    s["fresh"] = 1
    return s


def test_a_clean_save_writes_the_recording_from_the_journal(tmp_path: Path) -> None:
    path = tmp_path / "run.npz"
    rec = Recorder(path)
    for k0 in range(0, 5000, 500):
        s = _samples(k0, 500)
        rec.push_samples(s, s["index"] * 0.0005, State.MOVING)
    assert journal_path(path).exists()
    rec.save()
    assert path.exists() and not journal_path(path).exists()
    d = load(path)
    assert np.array_equal(d["k"], np.arange(5000))
    assert np.allclose(d["q_ref"], np.arange(5000) * 1e-3)


KILLED = textwrap.dedent("""
    import os, signal, sys, time
    import numpy as np
    from servo_rt.daemon import recorder
    from servo_rt.daemon.recorder import Recorder
    from servo_rt.daemon.servo import sample_dtype
    from servo_rt.daemon.state import State
    recorder.CHUNK_S = 0.05
    rec = Recorder(__import__("pathlib").Path(sys.argv[1]))
    k = 0
    while True:
        s = np.zeros(100, sample_dtype())
        s["index"] = np.arange(k, k + 100)
        s["fresh"] = 1
        rec.push_samples(s, s["index"] * 0.0005, State.MOVING)
        k += 100
        if k == 20000:
            print(rec.rows, flush=True)       # rows on disk before the kill
            os.kill(os.getpid(), signal.SIGKILL)
        time.sleep(0.001)
""")


def test_a_sigkilled_recording_is_read_from_its_journal(tmp_path: Path) -> None:
    path = tmp_path / "run.npz"
    p = subprocess.run([sys.executable, "-c", KILLED, str(path)], capture_output=True,
                       text=True, timeout=120, check=False)
    assert p.returncode == -signal.SIGKILL, p.stderr
    on_disk = int(p.stdout.split()[-1])
    assert not path.exists() and journal_path(path).exists()
    # a power loss in the middle of a write: half a record at the end
    with open(journal_path(path), "ab") as fh:
        fh.write(b"\0" * (DTYPE.itemsize // 2))
    d = load(path)
    n = len(d["k"])
    print(f"\n{n} rows recovered; {on_disk} were on disk at the kill; lost "
          f"{20000 - n} of 20000 (the last chunk)")
    assert n >= on_disk and np.array_equal(d["k"], np.arange(n))
    assert 20000 - n <= 0.05 / 0.0005 * 100 + 100      # at most about one chunk
    assert len(read_journal(journal_path(path))[0]) == n


def test_plot_reads_the_journal_of_a_run_that_did_not_end(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    from servo_rt.cli.main import main

    path = tmp_path / "run.npz"
    rec = Recorder(path)
    s = _samples(0, 4000)
    rec.push_samples(s, s["index"] * 0.0005, State.MOVING)
    rec.flush()                  # then the process dies: no save()
    assert main(["plot", str(path), "--out", str(tmp_path / "r.png")]) == 0
    assert (tmp_path / "r.png").stat().st_size > 0


def test_a_file_that_is_not_a_journal_is_refused(tmp_path: Path) -> None:
    bad = tmp_path / "x.npz.part"
    bad.write_bytes(os.urandom(64))
    with pytest.raises(InputError, match="not a servo-rt recording journal"):
        load(bad)


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_every_joint_is_recorded_and_read_back_by_name(tmp_path: Path, suffix: str) -> None:
    """Three joints' samples interleaved per tick (as the servo thread publishes them): each
    joint's rows come back under its name, in tick order, its own values; the journal of an
    unfinished run reads the same."""
    from servo_rt.daemon.recorder import load_joints

    names = ("base", "shoulder", "wrist")
    n = 1500
    path = tmp_path / f"robot{suffix}"
    rec = Recorder(path, joints=names)
    s = np.zeros(n * 3, sample_dtype())
    s["index"] = np.repeat(np.arange(n), 3)
    s["axis"] = np.tile(np.arange(3), n)
    s["ref_q"] = s["index"] * 1e-3 + 10.0 * s["axis"]
    s["fresh"] = 1
    for part in np.array_split(np.arange(len(s)), 9):
        rec.push_samples(s[part], s["index"][part] * 0.001, State.MOVING)
    rec.flush()
    unfinished = load_joints(path)              # the journal: no recording written yet
    rec.save()
    done = load_joints(path)
    for joints in (unfinished, done):
        assert list(joints) == list(names)
        for i, name in enumerate(names):
            d = joints[name]
            assert np.array_equal(d["k"], np.arange(n))
            assert np.allclose(d["q_ref"], np.arange(n) * 1e-3 + 10.0 * i)
    assert np.allclose(load(path)["q_ref"], np.arange(n) * 1e-3)          # default: joint 1
    assert np.allclose(load(path, "wrist")["q_ref"], np.arange(n) * 1e-3 + 20.0)
    with pytest.raises(InputError, match="no joint 'elbow'.*base, shoulder, wrist"):
        load(path, "elbow")


def test_rows_before_the_latch_keep_the_state_they_ran_in(tmp_path: Path) -> None:
    """The mainline reads samples, then the status: cycles that ran before C latched a
    fault can be read after the daemon's state became FAULT. They ran with torque in the
    state before (MOVING); FAULT starts at the cycle whose mode is the latched fault, and
    stays FAULT through the cycles C ran before it applied the fault reset."""
    from servo_rt.daemon.recorder import FAULT_MODE, STATE_CODES

    path = tmp_path / "run.npz"
    rec = Recorder(path)
    a = _samples(0, 100)
    rec.push_samples(a, a["index"] * 0.0005, State.MOVING)
    b = _samples(100, 50)
    b["mode"][20:] = FAULT_MODE                      # C latched the fault at tick 120
    rec.push_samples(b, b["index"] * 0.0005, State.FAULT)
    c = _samples(150, 30)
    c["mode"][:5] = FAULT_MODE                       # ... until the reset reached C
    rec.push_samples(c, c["index"] * 0.0005, State.FAULT)   # read before the state changed
    rec.save()
    st = load(path)["state"]
    moving, fault = STATE_CODES[State.MOVING], STATE_CODES[State.FAULT]
    assert np.all(st[:120] == moving) and np.all(st[120:] == fault)
