"""Real-time scheduling (SCHED_FIFO) for the processes of a run, as onboard control loops use it.

    [clock] rt_priority = 10      (swarm file)    zenswarm launch --rt-priority 10

0, the default, leaves every process under the normal scheduler. 1..98 puts each process of the
run (sim server, coordinator, radio, the router of `--network router`, the agents' fork server
and so every agent) on SCHED_FIFO at that priority, all equal but for the sim server's own loop
(one above, see below); the launcher itself stays normal. It is set before the process opens its
Zenoh session, so Zenoh's threads inherit it, and a forked agent inherits it from its fork
server. PX4 and ArduPilot run their loops on SCHED_FIFO on Linux for the same reason: a woken
control loop runs at once and is not preempted halfway by other work.

A task then runs until it blocks instead of being preempted halfway, which on a machine with
fewer cores than processes takes a fifth to a half less CPU per tick (docs/runtime_performance.md
gives the figures, `python -m benchmarks.runtime_speed --rt-priority 0 10`). The priorities
are equal: a ladder (sim server over coordinator over radio over agents) makes every message
preempt its receiver's reader. Only the sim server's loop thread runs one above the rest
(CLOCK_ABOVE), once its Zenoh session is open, so that its threads stay with the others: it is
the clock and the physics, which on a real swarm no robot's computer can delay, and its wake-up
would otherwise wait behind the agents' burst. The kernel's real-time throttling
(sched_rt_runtime_us, 95% by default) still leaves the rest of the machine a share if a run
saturates it.

No process is pinned to a CPU: a pinned real-time task has no other CPU to go to when another
of its priority holds its own, and an exiting child pinned to its fork server's CPU could then
never run.

It needs the right to: root, CAP_SYS_NICE, or an RLIMIT_RTPRIO (`ulimit -r`) of at least the
priority. Without it the launcher refuses the run before starting anything.
"""

from __future__ import annotations

import os
import threading

from agent.errors import ConfigError

FIELD = "clock: rt_priority"
CLOCK_ABOVE = 1  # the sim server's loop, above the rest of the run


def use_fifo(priority: int) -> None:
    """SCHED_FIFO at `priority` for the calling thread and every thread or child it starts
    from now on (0: nothing changes; RunSpec has checked the range)."""
    if not priority:
        return
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError as exc:
        raise ConfigError(
            f"{FIELD} {priority} needs the right to real-time scheduling (root, CAP_SYS_NICE"
            f" or `ulimit -r` ≥ {priority}): {exc.strerror}; or set it to 0"
        ) from None
    except OSError as exc:  # a priority this kernel does not have
        raise ConfigError(f"{FIELD} {priority} refused by the kernel: {exc.strerror}") from None


def check_allowed(priority: int) -> None:
    """Refuse a priority this user may not set, without changing the caller: the check runs
    on a thread of its own (Linux schedules each thread by itself)."""
    if not priority:
        return
    failure: list[ConfigError] = []

    def probe() -> None:
        try:
            use_fifo(priority)
        except ConfigError as exc:
            failure.append(exc)

    thread = threading.Thread(target=probe, name="rt-priority-probe", daemon=True)
    thread.start()
    thread.join(5.0)
    if failure:
        raise failure[0]
