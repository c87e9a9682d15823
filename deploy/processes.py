"""Child processes of a run: started in their own process group, stopped by PID, always.

`ProcessGroup` is a context manager: every process it started is stopped when the block ends,
normally, by an exception or by Ctrl-C, first with SIGTERM (clean shutdown: agents command a stop
and close Zenoh), then after a grace period with SIGKILL. Every wait has a timeout.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import time
from collections.abc import Sequence
from pathlib import Path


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
        proc = subprocess.Popen(
            list(argv),
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
            env=env,
            start_new_session=True,  # its own process group: its children are stopped with it
        )
        self.procs[name] = proc
        return proc

    def alive(self) -> list[str]:
        return [name for name, p in self.procs.items() if p.poll() is None]

    def stop(self, name: str) -> int | None:
        """SIGTERM the process group, wait up to grace_s, then SIGKILL. Returns the exit code."""
        proc = self.procs[name]
        if proc.poll() is None:
            self._signal(proc, signal.SIGTERM)
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=self.grace_s)
        return self._kill(name)

    def stop_all(self) -> dict[str, int | None]:
        """Stop every process at once: SIGTERM to all (the most recently started first), one
        grace period for all of them, then SIGKILL to those still running. Stopping them one
        after the other would add up the grace periods."""
        names = list(reversed(list(self.procs)))
        for name in names:
            if self.procs[name].poll() is None:
                self._signal(self.procs[name], signal.SIGTERM)
        deadline = time.monotonic() + self.grace_s
        while time.monotonic() < deadline and any(self.procs[n].poll() is None for n in names):
            time.sleep(0.02)
        return {name: self._kill(name) for name in names}

    def _kill(self, name: str) -> int | None:
        """SIGKILL the process group if the process still runs, wait for it, close its log."""
        proc = self.procs.pop(name)
        try:
            if proc.poll() is None:
                self._signal(proc, signal.SIGKILL)
                proc.wait(timeout=self.grace_s)
            return proc.returncode
        finally:
            if proc.stdout not in (None, subprocess.DEVNULL):
                proc.stdout.close()

    @staticmethod
    def _signal(proc: subprocess.Popen, sig: int) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, sig)  # the group the child leads, by its PID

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
