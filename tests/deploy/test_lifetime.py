"""No process outlives its run, however the run's own processes die (slow: `make test` runs
them). Processes are found by PID (the launcher's descendants) and signalled by PID; whatever
a failure leaves behind is killed by PID in the finalizer."""

import contextlib
import json
import signal
import subprocess
import sys
import time

import psutil
import pytest

pytestmark = pytest.mark.slow


@contextlib.contextmanager
def launcher(out, *flags: str, robots: int = 6, groups: int = 2, preexec=None):
    """`zenswarm launch` of a long run as a process of its own; yields (its Popen, the set of
    every process of its run, filled in by `wait_up`)."""
    argv = [sys.executable, "-m", "deploy.cli", "launch", "--robots", str(robots)]
    proc = subprocess.Popen(
        [*argv, "--groups", str(groups), "--out", str(out), "--quiet", *flags],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
        preexec_fn=preexec,
    )
    seen: set[psutil.Process] = set()
    try:
        yield proc, seen
    finally:
        for p in [*seen, psutil.Process(proc.pid) if proc.poll() is None else None]:
            if p is not None:
                with contextlib.suppress(psutil.Error):
                    p.kill()
        proc.wait(timeout=10)
        proc.stdout.close()
        proc.stderr.close()


def wait_up(proc, seen: set, count: int, timeout_s: float = 60.0) -> None:
    """Until the launcher has `count` descendants (all of them in `seen`), then 1 s more."""
    me = psutil.Process(proc.pid)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and len(seen) < count:
        seen |= set(me.children(recursive=True))
        time.sleep(0.2)
    assert len(seen) >= count, f"the run did not start: {len(seen)} processes"
    time.sleep(1.0)
    seen |= set(me.children(recursive=True))


def ended(p: psutil.Process) -> bool:
    """Whether a process has exited (a zombie has, though no one has reaped it yet)."""
    try:
        return p.status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


def role(proc, name: str) -> psutil.Process:
    """The launcher's child of a role (told by its command line, signalled by its PID)."""
    children = psutil.Process(proc.pid).children()
    (found,) = [p for p in children if f"deploy.cli {name} " in " ".join(p.cmdline()) + " "]
    return found


def test_a_killed_fork_server_is_reported_and_its_agents_stop(tmp_path):
    with launcher(tmp_path / "run", "--ticks", "100000") as (proc, seen):
        wait_up(proc, seen, 4 + 6)
        role(proc, "agents").send_signal(signal.SIGKILL)
        assert proc.wait(timeout=30) == 2
        err = proc.stderr.read().decode()
        assert "agents: was killed by SIGKILL" in err, err
        _, alive = psutil.wait_procs(list(seen), timeout=5)
        assert alive == [], f"left behind: {[p.pid for p in alive]}"


def test_a_dead_agent_is_reported_with_its_robot_and_signal(tmp_path):
    with launcher(tmp_path / "run", "--ticks", "100000") as (proc, seen):
        wait_up(proc, seen, 4 + 6)
        fork_server = role(proc, "agents")
        victim = min(fork_server.children(), key=lambda p: p.pid)  # robot 0's, forked first
        victim.send_signal(signal.SIGSEGV)
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 130
        log = (tmp_path / "run" / "logs" / "agents.log").read_text()
        assert f"robot 0's agent (pid {victim.pid}) was killed by SIGSEGV" in log, log
        _, alive = psutil.wait_procs(list(seen), timeout=5)
        assert alive == []


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_a_launcher_killed_with_sigkill_leaves_no_process(tmp_path, clock):
    """Every process the launcher started hears of its death from the kernel
    (PR_SET_PDEATHSIG) and stops cleanly, the agents forked by the fork server too."""
    with launcher(tmp_path / "run", "--ticks", "100000", "--clock", clock) as (proc, seen):
        wait_up(proc, seen, 4 + 6)
        proc.kill()
        killed_at = time.monotonic()
        proc.wait(timeout=10)
        running = list(seen)
        while running and time.monotonic() - killed_at < 10:  # bounded: 10 s
            running = [p for p in running if not ended(p)]
            time.sleep(0.01)
        took = time.monotonic() - killed_at
        assert running == [], f"left behind: {[p.pid for p in running]}"
        # Ended: exited, even if its new parent has yet to reap it (a zombie runs nothing).
        assert took <= 3.0, f"the run's processes took {took:.1f} s to stop"
        _, alive = psutil.wait_procs(list(seen), timeout=10)  # and reaped
        assert alive == [], f"never reaped: {[p.pid for p in alive]}"


def test_an_interrupted_run_writes_its_result_marked_as_interrupted(tmp_path):
    out = tmp_path / "run"
    with launcher(out, "--ticks", "100000") as (proc, seen):
        wait_up(proc, seen, 4 + 6)
        time.sleep(2.0)  # some ticks
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=60) == 130
        said = proc.stdout.read().decode()
        assert "interrupted after" in said and "result.json holds them" in said, said
    doc = json.loads((out / "result.json").read_text())
    assert doc["config"]["interrupted"] is True
    assert doc["config"]["runtime"]["ticks"] > 10


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM", "SIGINT, inherited ignored"])
def test_ctrl_c_stops_every_process_of_the_run(tmp_path, sig):
    """SIGINT to `zenswarm launch` (as a terminal's Ctrl-C does) or SIGTERM (a supervisor): it
    exits 130 and every process it started, agents included, is gone, also when it was started
    with SIGINT ignored (a background job of a script: Python then installs no handler of its
    own)."""
    ignored = (lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if "ignored" in sig else None
    flags = ("--ticks", "100000")
    with launcher(tmp_path / "run", *flags, robots=8, preexec=ignored) as (proc, seen):
        # The run is up: 4 role processes (sim server, coordinator, radio, fork server; on
        # hubs, no router) and 8 agents forked by the fork server.
        wait_up(proc, seen, 4 + 8)
        proc.send_signal(getattr(signal, sig.split(",")[0]))
        assert proc.wait(timeout=60) == 130
        assert b"interrupted" in proc.stderr.read()
        _, alive = psutil.wait_procs(list(seen), timeout=10)
        assert alive == [], f"left behind: {[p.pid for p in alive]}"
