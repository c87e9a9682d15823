"""Real-time scheduling of a run's processes (`rt_priority`): refused cleanly without the right,
inherited by the threads a process starts, never applied to the launcher itself."""

import os
import subprocess
import sys

import pytest

from agent import policy as policy_mod
from agent.errors import ConfigError
from deploy import priority
from deploy.launch import launch
from sim.scenario import Scenario
from sim.spec import RunSpec


def fifo_allowed() -> bool:
    try:
        priority.check_allowed(1)
    except ConfigError:
        return False
    return True


needs_right = pytest.mark.skipif(not fifo_allowed(), reason="no right to SCHED_FIFO here")


def refuse(*_args):
    raise PermissionError(1, "Operation not permitted")


def test_without_the_right_it_is_refused_naming_the_value(monkeypatch):
    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    with pytest.raises(ConfigError) as err:
        priority.use_fifo(10)
    message = str(err.value)
    assert message.startswith("clock: rt_priority 10 needs the right to real-time scheduling")
    assert "Operation not permitted" in message and "set it to 0" in message


def test_a_priority_the_kernel_refuses_is_named():
    with pytest.raises(ConfigError, match=r"clock: rt_priority 200 refused by the kernel"):
        priority.use_fifo(200)  # past RunSpec's check: an internal role's flag


def test_a_launch_without_the_right_starts_nothing(monkeypatch, tmp_path):
    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    spec = RunSpec(Scenario(4, 2), 10, str(policy_mod.shipped_path(2)), rt_priority=10)
    with pytest.raises(ConfigError, match="rt_priority 10 needs the right"):
        launch(spec, tmp_path / "run", progress=False, plots=False)
    assert not (tmp_path / "run" / "logs").exists()  # no process was started


def test_priority_zero_changes_nothing(monkeypatch):
    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    priority.use_fifo(0)
    priority.check_allowed(0)


@pytest.mark.parametrize("value", [-1, 99, True, 2.5])
def test_the_run_spec_refuses_a_priority_out_of_range(value):
    with pytest.raises(ConfigError, match=rf"clock: rt_priority {value!r} must be an integer"):
        RunSpec(Scenario(4, 2), 10, str(policy_mod.shipped_path(2)), rt_priority=value)


@needs_right
def test_the_check_leaves_the_caller_on_the_normal_scheduler():
    before = os.sched_getscheduler(0)
    priority.check_allowed(5)
    assert os.sched_getscheduler(0) == before == os.SCHED_OTHER


@needs_right
def test_threads_started_after_it_inherit_the_priority():
    """In a process of its own (this one stays as it is): Zenoh's threads start after it."""
    code = (
        "import os, threading\n"
        "from deploy.priority import use_fifo\n"
        "use_fifo(3)\n"
        "seen = []\n"
        "t = threading.Thread(target=lambda: seen.append(("
        "os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)))\n"
        "t.start(); t.join()\n"
        "print(os.sched_getscheduler(0), os.sched_getparam(0).sched_priority, *seen[0])\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True
    )
    assert out.stdout.split() == [str(os.SCHED_FIFO), "3", str(os.SCHED_FIFO), "3"]
