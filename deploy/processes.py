"""Child processes of a run: started in their own process group, stopped by PID, always.

`ProcessGroup` is a context manager: every process it started is stopped when the block ends,
normally, by an exception or by Ctrl-C, first with SIGTERM (clean shutdown: agents command a stop
and close Zenoh), then after a grace period with SIGKILL. A group is signalled by its id (the
leader's PID) also when its leader has died: the processes it forked (the agents of a fork
server) are stopped with it. Every child also gets SIGTERM from the kernel when the process
that started it dies (`die_with_parent`), so a launcher killed with SIGKILL leaves no process
behind. Every wait has a timeout.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import subprocess
import time
from collections.abc import Sequence
from pathlib import Path

PR_SET_PDEATHSIG = 1  # linux/prctl.h
_libc = ctypes.CDLL(None, use_errno=True)


def die_with_parent(parent_pid: int, sig: int = signal.SIGTERM) -> None:
    """Have the kernel send this process `sig` when its parent dies (PR_SET_PDEATHSIG); a
    parent that died before the call ends this process at once."""
    if _libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) != 0:
        raise OSError(ctypes.get_errno(), "prctl(PR_SET_PDEATHSIG) failed")
    if os.getppid() != parent_pid:
        os._exit(128 + int(sig))


def group_exists(pgid: int) -> bool:
    """Whether any process of the group is left that is not a zombie (a zombie has ended; its
    parent, or in a container no one, has yet to reap it)."""
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()  # after "pid (comm)"
        except (OSError, IndexError):
            continue
        if int(fields[2]) == pgid and fields[0] != "Z":  # state, ppid, pgrp
            return True
    return False


class ProcessGroup:
    """The processes of one run, each in a new session (its own process group)."""

    def __init__(self, grace_s: float = 3.0, log_dir: Path | None = None):
        self.grace_s = grace_s
        self.log_dir = log_dir
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, name: str, argv: Sequence[str], env: dict | None = None) -> subprocess.Popen:
        if name in self.procs:
            raise ValueError(f"a process named {name!r} is already running")
        out = subprocess.DEVNULL
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            out = open(self.log_dir / f"{name}.log", "wb")  # noqa: SIM115 (closed in stop)
        parent = os.getpid()
        proc = subprocess.Popen(
            list(argv),
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
            env=env,
            start_new_session=True,  # its own process group: its children are stopped with it
            preexec_fn=lambda: die_with_parent(parent),
        )
        self.procs[name] = proc
        return proc

    def alive(self) -> list[str]:
        return [name for name, p in self.procs.items() if p.poll() is None]

    def stop(self, name: str) -> int | None:
        """SIGTERM the process group, wait up to grace_s, then SIGKILL. Returns the exit code."""
        self._signal(self.procs[name], signal.SIGTERM)
        wait_until(lambda: not self._running(name), self.grace_s)  # one grace period in all
        return self._kill(name)

    def stop_all(self) -> dict[str, int | None]:
        """Stop every process at once: SIGTERM to all (the most recently started first), one
        grace period for all of them, then SIGKILL to those still running. Stopping them one
        after the other would add up the grace periods."""
        names = list(reversed(list(self.procs)))
        for name in names:
            self._signal(self.procs[name], signal.SIGTERM)
        deadline = time.monotonic() + self.grace_s
        while time.monotonic() < deadline and any(self._running(n) for n in names):
            time.sleep(0.02)
        return {name: self._kill(name) for name in names}

    def _running(self, name: str) -> bool:
        """Whether the process, or any process of its group, still runs."""
        proc = self.procs[name]
        return proc.poll() is None or group_exists(proc.pid)

    def _kill(self, name: str) -> int | None:
        """SIGKILL what is left of the process group (the leader, and what it forked, even
        when the leader has died), wait for it, close its log."""
        proc = self.procs[name]
        try:
            if self._running(name):
                self._signal(proc, signal.SIGKILL)
                proc.wait(timeout=self.grace_s)
                wait_until(lambda: not group_exists(proc.pid), self.grace_s)
            return proc.returncode
        finally:
            del self.procs[name]
            if proc.stdout not in (None, subprocess.DEVNULL):
                proc.stdout.close()

    @staticmethod
    def _signal(proc: subprocess.Popen, sig: int) -> None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(proc.pid, sig)  # the group the child leads (or led), by its id

    def __enter__(self) -> ProcessGroup:
        return self

    def __exit__(self, *exc) -> None:
        self.stop_all()


def wait_until(predicate, timeout_s: float, poll_s: float = 0.02) -> bool:
    """Poll predicate until it is true or timeout_s passes; returns whether it became true."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll_s)
    return bool(predicate())
