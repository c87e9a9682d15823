"""A swarm of real agent processes over loopback Zenoh (slow: `make test` runs them)."""

import os

import numpy as np
import pytest

from agent import policy as policy_mod
from deploy.launch import launch
from sim.dynamics import point_mass
from sim.gnn import GNNController
from sim.scenario import Scenario
from sim.spec import RunSpec

pytestmark = pytest.mark.slow


def processes_mentioning(text: str) -> list[int]:
    """PIDs whose command line mentions text (read-only: nothing is signalled by name)."""
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit() and int(entry) != os.getpid():
            try:
                with open(f"/proc/{entry}/cmdline", "rb") as f:
                    if text.encode() in f.read():
                        found.append(int(entry))
            except OSError:
                pass
    return found


@pytest.fixture(scope="module")
def run12(tmp_path_factory):
    out = tmp_path_factory.mktemp("launch12")
    spec = RunSpec(Scenario(12, 3), 300, str(policy_mod.shipped_path(2)), seed=3)
    return spec, out, launch(spec, out, progress=False)


def test_distributed_run_reproduces_the_in_process_rollout(run12):
    spec, out, res = run12
    sc = spec.scenario
    traj = np.load(out / "trajectory.npz")["trajectory"]
    assert traj.shape == (301, 12, 2) and res["runtime"]["missed_commands"] == 0
    gnn = GNNController(policy_mod.load(spec.policy, dim=2), sc)
    state = point_mass.State(spec.initial_positions()[None].copy(), np.zeros((1, 12, 2)))
    worst = 0.0
    for t in range(spec.ticks):
        worst = max(worst, float(np.abs(state.pos[0] - traj[t]).max()))
        state = point_mass.step(state, gnn(state.pos, state.vel), point_mass.Params(), sc.dt_s)
    worst = max(worst, float(np.abs(state.pos[0] - traj[-1]).max()))
    assert worst < 1e-6


def test_the_run_directory_has_the_foundation_outputs(run12):
    _, out, res = run12
    for name in ("result.json", "metrics.png", "snapshots.png", "trajectory.npz", "spec.json"):
        assert (out / name).is_file()
    assert res["result"]["schema"] == 1 and res["result"]["config"]["clock"] == "lockstep"


def test_no_process_of_the_run_is_left(run12):
    _, out, _ = run12
    assert processes_mentioning(str(out / "spec.json")) == []
