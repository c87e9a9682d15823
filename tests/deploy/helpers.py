"""Shared checks of the distributed-run tests."""

import numpy as np

from agent import policy as policy_mod
from sim.dynamics import model
from sim.gnn import GNNController
from sim.spec import RunSpec


def deviation_from_in_process(spec: RunSpec, traj: np.ndarray) -> float:
    """The largest distance [m], over every tick, between a distributed run's trajectory
    (T + 1, N, D) and the in-process batched rollout of the same policy from the same start."""
    sc = spec.scenario
    gnn = GNNController(policy_mod.load(spec.policy, dim=sc.dim), sc)
    dynamics = model(sc.dynamics)
    params = dynamics.params(sc)
    state = dynamics.initial(spec.initial_positions()[None].copy(), None, params)
    worst = 0.0
    for t in range(len(traj) - 1):
        pos, vel = dynamics.observe(state)
        worst = max(worst, float(np.abs(pos[0] - traj[t]).max()))
        state = dynamics.step(state, gnn(pos, vel), params, sc.dt_s)
    return max(worst, float(np.abs(dynamics.observe(state)[0][0] - traj[-1]).max()))


def inject_live(
    answers: list,
    requests: list[list[str]],
    delay_s: float,
    after_ticks: int = 0,
    rt_priority: int = 0,
):
    """An on_poll for `launch`: once the sim server runs, a thread waits delay_s (and, with
    after_ticks, until the sim server has published that many ticks of truth; it gives up
    after 60 s without one) and then runs `zenswarm fault` with each request's arguments
    against the run's sim server, appending each finished process to answers (after a None
    that marks the start).
    With rt_priority, the requests run on SCHED_FIFO at it, as the run's processes do: on the
    normal scheduler they would wait for the cores a saturating run leaves (measured: 4.6 s
    for one request, 400 ticks)."""
    import subprocess
    import sys
    import threading
    import time

    from agent.keys import Keys
    from agent.transport import open_session
    from deploy.priority import use_fifo
    from deploy.roles import launched

    def on_poll(group) -> None:
        if answers or "sim-server" not in group.procs:
            return
        argv = group.procs["sim-server"].args  # it listens (hubs) or is the router's client
        endpoint = argv[argv.index("--listen" if "--listen" in argv else "--connect") + 1]

        def wait_for_ticks() -> None:
            seen = threading.Semaphore(0)
            # A peer, as the run's processes are: it retries until the sim server listens.
            with open_session(launched("peer", [endpoint], [])) as session:
                sub = session.declare_subscriber(Keys().truth, lambda _: seen.release())
                for _ in range(after_ticks):
                    if not seen.acquire(timeout=60.0):
                        break
                sub.undeclare()

        def ask() -> None:
            use_fifo(rt_priority)  # this thread, and the processes it starts
            time.sleep(delay_s)
            if after_ticks:
                wait_for_ticks()
            for extra in requests:
                answers.append(
                    subprocess.run(
                        [
                            sys.executable,
                            "-m",
                            "deploy.cli",
                            "fault",
                            *extra,
                            "--connect",
                            endpoint,
                        ],
                        capture_output=True,
                        text=True,
                        timeout=60,
                    )
                )

        answers.append(None)
        threading.Thread(target=ask, daemon=True).start()

    return on_poll


def kill_one_agent(killed: dict, n_agents: int, after_s: float, index: int = 3):
    """An on_poll for `launch`: once all n_agents agent processes have run after_s, SIGKILL one
    of them (the index-th by PID), by its PID; killed["at"] is then its monotonic time."""
    import os
    import signal
    import time

    import psutil

    def on_poll(group) -> None:
        if "at" in killed or "agents" not in group.procs:
            return
        try:
            agents = sorted(p.pid for p in psutil.Process(group.procs["agents"].pid).children())
        except psutil.Error:
            return
        if len(agents) == n_agents:
            killed.setdefault("seen", time.monotonic())
            if time.monotonic() - killed["seen"] > after_s:
                os.kill(agents[index], signal.SIGKILL)
                killed["at"] = time.monotonic()

    return on_poll
