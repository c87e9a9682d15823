"""Process supervision: nothing a run starts outlives it, whatever way the run ends."""

import os
import sys

import pytest

from deploy.processes import ProcessGroup, wait_until

SLEEPER = [sys.executable, "-c", "import time; time.sleep(60)"]
# Ignores SIGTERM and starts a grandchild: must still be gone after stop.
STUBBORN = [
    sys.executable,
    "-c",
    "import signal, subprocess, sys, time; signal.signal(signal.SIGTERM, signal.SIG_IGN);"
    "subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)']); time.sleep(60)",
]


def gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    # A zombie still answers; it is gone for our purposes once reaped or defunct.
    with open(f"/proc/{pid}/stat") as f:
        return f.read().split()[2] == "Z"


def group_members(pgid: int) -> list[int]:
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                if os.getpgid(int(entry)) == pgid and not gone(int(entry)):
                    out.append(int(entry))
            except ProcessLookupError:
                pass
    return out


def test_processes_are_stopped_at_the_end_of_the_block():
    with ProcessGroup(grace_s=1.0) as group:
        pids = [group.start(f"p{i}", SLEEPER).pid for i in range(3)]
        assert len(group.alive()) == 3
    assert all(gone(pid) for pid in pids)


def test_processes_are_stopped_when_the_run_fails():
    pids = []
    with pytest.raises(RuntimeError), ProcessGroup(grace_s=1.0) as group:
        pids.append(group.start("p", SLEEPER).pid)
        raise RuntimeError("a test failed")
    assert gone(pids[0])


def test_a_process_that_ignores_sigterm_and_its_children_are_killed():
    with ProcessGroup(grace_s=0.5) as group:
        proc = group.start("stubborn", STUBBORN)
        assert wait_until(lambda: len(group_members(proc.pid)) == 2, 10.0)
    assert wait_until(lambda: not group_members(proc.pid), 5.0)


def test_stubborn_processes_share_one_grace_period():
    """Three processes that ignore SIGTERM are all killed after one grace period, not three."""
    import time

    group = ProcessGroup(grace_s=0.5)
    procs = [group.start(f"stubborn{i}", STUBBORN) for i in range(3)]
    try:
        assert wait_until(lambda: all(len(group_members(p.pid)) == 2 for p in procs), 10.0)
        started = time.monotonic()
        group.stop_all()
        assert time.monotonic() - started < 1.2  # one after the other: at least 1.5 s
    finally:
        group.stop_all()
    assert wait_until(lambda: not any(group_members(p.pid) for p in procs), 5.0)


def test_the_run_s_processes_get_one_malloc_arena_unless_told_otherwise(monkeypatch):
    from deploy.launch import child_env

    monkeypatch.delenv("MALLOC_ARENA_MAX", raising=False)
    assert child_env()["MALLOC_ARENA_MAX"] == "1"
    monkeypatch.setenv("MALLOC_ARENA_MAX", "4")
    assert child_env()["MALLOC_ARENA_MAX"] == "4"


def test_the_children_of_a_leader_that_died_are_stopped_with_its_group():
    """A fork server killed with SIGKILL leaves its children in its group: stop reaches them
    by the group's id although its leader is gone."""
    import signal

    forker = [
        sys.executable,
        "-c",
        "import subprocess, sys, time;"
        "subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)']); time.sleep(60)",
    ]
    with ProcessGroup(grace_s=2.0) as group:
        proc = group.start("forker", forker)
        assert wait_until(lambda: len(group_members(proc.pid)) == 2, 10.0)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=5)
        (orphan,) = group_members(proc.pid)
        assert group.stop("forker") == -signal.SIGKILL
        assert wait_until(lambda: gone(orphan), 5.0)
