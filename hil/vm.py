#!/usr/bin/env python3
"""Run a command inside a virtme-ng VM that has real SocketCAN (``vcan0``), recording candump.

The machines' own kernel has no CAN, so this boots the newest ``/boot/vmlinuz-*`` (Debian's
``linux-image-amd64``) under QEMU with software emulation (TCG; KVM hangs here) and the host's
root file system mounted read-only over 9p. Inside, the guest script loads ``vcan``, creates and
raises the interfaces, optionally starts ``candump -L vcan0 > RWDIR/candump.log``, runs the
command in ``cwd`` (default: the caller's working directory, which the guest sees at the same
path), stops candump (SIGINT, so it flushes) and writes the exit status to ``RWDIR``. Only
``RWDIR`` is writable from the guest; the guest has no network device (no ``--network``).

Library use (stdlib only)::

    import sys; sys.path.insert(0, "<repo>/hil")
    from vm import run_in_vm, vm_available

    ok, why = vm_available()        # for pytest.skip(why)
    r = run_in_vm(["python", "-m", "pytest", "-q", "tests/e2e", "-m", "vcan"],
                  rwdir=tmp_path, timeout=600, env={"PATH": f"{venv}/bin:/usr/bin:/bin"})
    r.returncode, r.stdout, r.stderr, r.candump_log   # Path of RWDIR/candump.log (or None)

CLI::

    python hil/vm.py --rwdir out [--timeout 600] [--no-candump] [--cwd DIR] -- COMMAND [ARG...]

exits with the guest command's status (124 on timeout, 125 when the VM could not run it).
The command is a list (run as is) or a string (run by ``sh -c``). It may be any length: the
guest script is written to ``RWDIR/.hil/guest.sh`` rather than passed on the kernel command line.

Expect about 15-25 s of boot and teardown on these machines, and code inside running several
times slower than on the host: use the VM for functional tests, never for timing.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

__all__ = [
    "VMError",
    "VMResult",
    "find_kernel",
    "find_vng",
    "missing_vm_tools",
    "run_in_vm",
    "vm_available",
]

TIMEOUT_STATUS = 124
NOT_RUN_STATUS = 125
_HIL_DIR = ".hil"
_SAFE_PATH = re.compile(r"^[A-Za-z0-9_./+@:-]+$")  # virtme passes mount paths on the kernel cmdline


class VMError(RuntimeError):
    """The VM cannot be started here (tool or kernel missing, bad rwdir)."""


@dataclass
class VMResult:
    """Outcome of run_in_vm().

    returncode: the guest command's exit status; 124 if the timeout hit, 125 if the guest never
    ran the command (boot failure; see stdout/stderr and ``vng_returncode``).
    """

    command: str
    returncode: int
    stdout: str
    stderr: str
    rwdir: Path
    candump_log: Path | None
    duration: float
    timed_out: bool = False
    booted: bool = False
    vng_returncode: int | None = None
    vng_argv: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.returncode == 0

    def candump_lines(self) -> list[str]:
        """Lines of the candump log (``(ts) vcan0 123#DEADBEEF``), [] when none."""
        if self.candump_log is None or not self.candump_log.exists():
            return []
        return self.candump_log.read_text(errors="replace").splitlines()


def find_kernel(kernel: str | os.PathLike[str] | None = None) -> Path:
    """The kernel to boot: ``kernel`` or $HIL_KERNEL if given, else the newest /boot/vmlinuz-*."""
    chosen = kernel or os.environ.get("HIL_KERNEL")
    if chosen:
        p = Path(chosen)
        if not p.is_file():
            raise VMError(f"kernel {p} does not exist")
        return p
    cands = sorted(Path("/boot").glob("vmlinuz-*"), key=lambda p: _version_key(p.name))
    if not cands:
        raise VMError("no /boot/vmlinuz-* kernel: apt-get install linux-image-amd64 "
                      "(or run hil/setup-ci.sh)")
    return cands[-1]


def _version_key(name: str) -> list[object]:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", name)]


def find_vng(vng: str | os.PathLike[str] | None = None) -> Path | None:
    """virtme-ng's ``vng``: argument, $HIL_VNG, PATH, this Python's bin/, <repo>/.venv/bin/."""
    explicit = vng or os.environ.get("HIL_VNG")
    if explicit:  # asked for one: that one or none
        ok = Path(explicit).is_file() and os.access(explicit, os.X_OK)
        return Path(explicit) if ok else None
    cands = [shutil.which("vng"), Path(sys.prefix) / "bin" / "vng",
             Path(__file__).resolve().parent.parent / ".venv/bin/vng"]
    for c in cands:
        if c and Path(c).is_file() and os.access(c, os.X_OK):
            return Path(c)
    return None


def missing_vm_tools(kernel: str | os.PathLike[str] | None = None,
                     vng: str | os.PathLike[str] | None = None) -> list[str]:
    """What is missing to boot the VM, each item with its fix; [] when all is there."""
    missing: list[str] = []
    v = find_vng(vng)
    if v is None:
        where = f" at {vng or os.environ.get('HIL_VNG')}" if vng or os.environ.get("HIL_VNG") else ""
        missing.append(f"vng{where} (pip install virtme-ng into the project venv; "
                       "hil/setup-ci.sh)")
    elif not (v.parent / "virtme-run").exists() and shutil.which("virtme-run") is None:
        missing.append(f"virtme-run beside {v} (reinstall virtme-ng)")
    if shutil.which("qemu-system-x86_64") is None:
        missing.append("qemu-system-x86_64 (apt-get install qemu-system-x86)")
    try:
        k = find_kernel(kernel)
        release = k.name.removeprefix("vmlinuz-")
        if not os.access(k, os.R_OK):
            missing.append(f"read access to {k} (run as root)")
        if not list(Path(f"/lib/modules/{release}").glob("kernel/drivers/net/can/vcan.ko*")):
            missing.append(f"vcan module for {release} in /lib/modules (linux-image-amd64)")
    except VMError as e:
        missing.append(str(e))
    for tool, pkg in (("busybox", "busybox-static"), ("modprobe", "kmod"), ("ip", "iproute2"),
                      ("candump", "can-utils")):
        if shutil.which(tool) is None and not Path(f"/sbin/{tool}").exists():
            missing.append(f"{tool} (apt-get install {pkg})")
    return missing


def vm_available(kernel: str | None = None, vng: str | None = None) -> tuple[bool, str]:
    """(True, "") if run_in_vm can boot here, else (False, reason) -- for pytest skips."""
    if os.geteuid() != 0:
        return False, "needs root (reads /boot/vmlinuz-*, loads modules in the guest)"
    missing = missing_vm_tools(kernel, vng)
    if missing:
        return False, "missing: " + "; ".join(missing)
    return True, ""


def _guest_script(command: str, rwdir: Path, cwd: Path, env: Mapping[str, str],
                  ifaces: Sequence[str], candump: bool) -> str:
    hil = rwdir / _HIL_DIR
    q = shlex.quote
    lines = [
        "#!/bin/sh",
        "# generated by hil/vm.py; runs inside the virtme-ng guest",
        f"echo booted > {q(str(hil / 'booted'))}",
        "fail() { echo \"hil guest: $*\" >&2; sync; exit " + str(NOT_RUN_STATUS) + "; }",
        "modprobe vcan || fail 'modprobe vcan failed'",
        "modprobe can_raw 2>/dev/null",
    ]
    for i in ifaces:
        lines.append(f"ip link add dev {q(i)} type vcan && ip link set up {q(i)} "
                     f"|| fail 'cannot create {i}'")
    if candump:
        dump = " ".join(q(i) for i in ifaces)
        lines += [
            (f"candump -L {dump} > {q(str(rwdir / 'candump.log'))} "
             f"2> {q(str(hil / 'candump.err'))} &"),
            "CANDUMP=$!",
            # ready when its raw socket shows up in the receive lists (or after 5 s)
            ("n=0; while [ $n -lt 50 ] && ! grep -q ' raw' /proc/net/can/rcvlist_all "
             "2>/dev/null; do sleep 0.1; n=$((n+1)); done"),
        ]
    for k, v in env.items():
        if not re.match(r"^[A-Za-z_][A-Za-z0-9_]*$", k):
            raise VMError(f"bad environment variable name {k!r}")
        lines.append(f"export {k}={q(v)}")
    lines += [
        f"cd {q(str(cwd))} || fail 'cannot cd to {cwd}'",
        f"sh -c {q(command)}",
        "rc=$?",
    ]
    if candump:
        lines += ["kill -INT $CANDUMP 2>/dev/null; wait $CANDUMP 2>/dev/null"]
    lines += [f"echo $rc > {q(str(hil / 'rc'))}", "sync", "exit $rc", ""]
    return "\n".join(lines)


def run_in_vm(
    command: str | Sequence[str],
    rwdir: str | os.PathLike[str],
    timeout: float = 600.0,
    *,
    candump: bool = True,
    cwd: str | os.PathLike[str] | None = None,
    env: Mapping[str, str] | None = None,
    ifaces: Sequence[str] = ("vcan0",),
    kernel: str | os.PathLike[str] | None = None,
    vng: str | os.PathLike[str] | None = None,
    memory: str = "1G",
    cpus: int = 2,
    extra_rwdirs: Sequence[str | os.PathLike[str]] = (),
    vng_args: Sequence[str] = (),
) -> VMResult:
    """Boot the VM, run ``command`` in it, return its status, output and the candump log.

    command: argv list (quoted for the shell) or a shell string.
    rwdir: created if needed; the only place the guest can write (besides ``extra_rwdirs``).
        Gets candump.log and .hil/ (guest.sh, rc, candump.err).
    timeout: seconds for boot + command + teardown; then the VM is killed (returncode 124).
    cwd: guest working directory (host path, visible read-only); default os.getcwd().
    env: variables exported in the guest (the guest does NOT inherit the caller's environment;
        its PATH is /sbin:/usr/sbin:/bin:/usr/bin:... without any venv).
    Raises VMError when vng, qemu or the kernel is missing, or rwdir is unusable.
    """
    missing = missing_vm_tools(kernel, vng)
    if missing:
        raise VMError("cannot boot the HIL VM, missing: " + "; ".join(missing))
    vng_path = find_vng(vng)
    assert vng_path is not None
    k = find_kernel(kernel)
    cmd = command if isinstance(command, str) else shlex.join(command)
    rw = Path(rwdir).resolve()
    rw.mkdir(parents=True, exist_ok=True)
    guest_cwd = Path(cwd).resolve() if cwd is not None else Path.cwd()
    for p in (rw, *(Path(d).resolve() for d in extra_rwdirs)):
        if not _SAFE_PATH.match(str(p)):
            raise VMError(f"rwdir {p} must match {_SAFE_PATH.pattern} (virtme passes it on "
                          "the kernel command line)")
    hil = rw / _HIL_DIR
    hil.mkdir(exist_ok=True)
    for stale in ("rc", "booted", "candump.err"):
        with contextlib.suppress(FileNotFoundError):
            (hil / stale).unlink()
    log = rw / "candump.log"
    with contextlib.suppress(FileNotFoundError):
        log.unlink()
    script = hil / "guest.sh"
    script.write_text(_guest_script(cmd, rw, guest_cwd, env or {}, ifaces, candump))

    argv = [str(vng_path), "--disable-kvm", "--force-9p", "-r", str(k),
            "--memory", memory, "--cpus", str(cpus), "--rwdir", str(rw)]
    for d in extra_rwdirs:
        argv += ["--rwdir", str(Path(d).resolve())]
    argv += [*vng_args, "--exec", f"sh {shlex.quote(str(script))}"]
    host_env = dict(os.environ)
    host_env["PATH"] = f"{vng_path.parent}{os.pathsep}{host_env.get('PATH', '/usr/bin:/bin')}"

    t0 = time.monotonic()
    proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=host_env, start_new_session=True,
                            cwd=str(guest_cwd))
    timed_out = False
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        timed_out = True
        _kill_group(proc)
        out, err = proc.communicate()
    except BaseException:
        _kill_group(proc)
        proc.communicate()
        raise
    _kill_group(proc)  # nothing of the VM may outlive the call
    duration = time.monotonic() - t0

    booted = (hil / "booted").exists()
    rc_file = hil / "rc"
    if timed_out:
        rc = TIMEOUT_STATUS
    elif rc_file.exists() and rc_file.read_text().strip().lstrip("-").isdigit():
        rc = int(rc_file.read_text().strip())
    elif booted and proc.returncode not in (None, 0):
        rc = proc.returncode  # guest script's own failure (e.g. 125 from fail())
    else:
        rc = NOT_RUN_STATUS
    return VMResult(
        command=cmd, returncode=rc, stdout=out.decode(errors="replace"),
        stderr=err.decode(errors="replace"), rwdir=rw,
        candump_log=log if candump and log.exists() else None, duration=duration,
        timed_out=timed_out, booted=booted, vng_returncode=proc.returncode, vng_argv=argv,
    )


def _kill_group(proc: subprocess.Popen[bytes]) -> None:
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except (ProcessLookupError, PermissionError):
            return
        if sig == signal.SIGTERM:
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline:
                proc.poll()  # reap the leader: a zombie leader still "exists" for killpg
                try:
                    os.killpg(proc.pid, 0)
                except ProcessLookupError:
                    return
                time.sleep(0.05)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(5)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="vm.py",
        description="Run COMMAND in a virtme-ng VM with vcan0 up and candump recording.",
        epilog="Example: vm.py --rwdir out --env PATH=$PWD/.venv/bin:/usr/bin:/bin -- "
        "python -m pytest -q -p no:cacheprovider tests/hil -m vm_guest",
    )
    ap.add_argument("--rwdir", help="writable dir for results and candump.log (required)")
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds (default 600)")
    ap.add_argument("--no-candump", action="store_true", help="do not record candump.log")
    ap.add_argument("--cwd", default=None, help="guest working directory (default: current)")
    ap.add_argument("--env", action="append", default=[], metavar="K=V",
                    help="export K=V in the guest (repeatable)")
    ap.add_argument("--iface", action="append", default=None, metavar="NAME",
                    help="vcan interface to create (repeatable; default vcan0)")
    ap.add_argument("--kernel", default=None, help="kernel image (default newest /boot/vmlinuz-*)")
    ap.add_argument("--memory", default="1G")
    ap.add_argument("--cpus", type=int, default=2)
    ap.add_argument("--check", action="store_true", help="only report what is missing")
    ap.add_argument("command", nargs=argparse.REMAINDER, help="-- COMMAND [ARG...]")
    args = ap.parse_args(argv)
    if args.check:
        ok, why = vm_available(args.kernel)
        print("vm: ok" if ok else f"vm: unavailable: {why}")
        return 0 if ok else 1
    command = list(args.command)
    if command[:1] == ["--"]:
        command = command[1:]
    if not command:
        ap.error("no COMMAND given")
    if not args.rwdir:
        ap.error("--rwdir is required")
    env = {}
    for kv in args.env:
        k, sep, v = kv.partition("=")
        if not sep:
            ap.error(f"--env {kv!r}: expected K=V")
        env[k] = v
    try:
        r = run_in_vm(command if len(command) > 1 else command[0], args.rwdir, args.timeout,
                      candump=not args.no_candump, cwd=args.cwd, env=env,
                      ifaces=args.iface or ("vcan0",), kernel=args.kernel,
                      memory=args.memory, cpus=args.cpus)
    except VMError as e:
        print(f"vm.py: {e}", file=sys.stderr)
        return NOT_RUN_STATUS
    sys.stdout.write(r.stdout)
    sys.stderr.write(r.stderr)
    note = "timed out" if r.timed_out else ("never ran the command" if r.returncode ==
                                            NOT_RUN_STATUS and not r.booted else f"exit {r.returncode}")
    print(f"vm.py: {note} after {r.duration:.1f} s; candump log: {r.candump_log or 'none'}",
          file=sys.stderr)
    return r.returncode


if __name__ == "__main__":
    sys.exit(main())
