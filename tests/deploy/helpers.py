"""Shared checks of the distributed-run tests."""

import numpy as np

from agent import policy as policy_mod
from sim.dynamics import point_mass
from sim.gnn import GNNController
from sim.spec import RunSpec


def deviation_from_in_process(spec: RunSpec, traj: np.ndarray) -> float:
    """The largest distance [m], over every tick, between a distributed run's trajectory
    (T + 1, N, D) and the in-process batched rollout of the same policy from the same start."""
    sc = spec.scenario
    gnn = GNNController(policy_mod.load(spec.policy, dim=sc.dim), sc)
    pos0 = spec.initial_positions()[None].copy()
    state = point_mass.State(pos0, np.zeros_like(pos0))
    worst = 0.0
    for t in range(len(traj) - 1):
        worst = max(worst, float(np.abs(state.pos[0] - traj[t]).max()))
        state = point_mass.step(state, gnn(state.pos, state.vel), point_mass.Params(), sc.dt_s)
    return max(worst, float(np.abs(state.pos[0] - traj[-1]).max()))


def inject_live(answers: list, requests: list[list[str]], delay_s: float):
    """An on_poll for `launch`: once the sim server runs, a thread waits delay_s and then runs
    `zenswarm fault` with each request's arguments against the run's sim server, appending each
    finished process to answers (after a None that marks the start)."""
    import subprocess
    import sys
    import threading
    import time

    def on_poll(group) -> None:
        if answers or "sim-server" not in group.procs:
            return
        argv = group.procs["sim-server"].args  # it listens (hubs) or is the router's client
        endpoint = argv[argv.index("--listen" if "--listen" in argv else "--connect") + 1]

        def ask() -> None:
            time.sleep(delay_s)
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
