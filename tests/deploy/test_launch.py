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


def test_a_killed_agent_brakes_and_the_swarm_carries_on(tmp_path):
    faults = ({"kind": "kill", "at_tick": 40, "robots": [2]},)
    spec = RunSpec(
        Scenario(6, 2), 120, str(policy_mod.shipped_path(2)), seed=5, wait_s=5.0, faults=faults
    )
    res = launch(spec, tmp_path, progress=False)
    traj = np.load(tmp_path / "trajectory.npz")["trajectory"]
    assert res["runtime"]["ticks"] == 120  # the run did not hang on the dead agent
    # Robot 2's commands are missing from tick 40 on (a few rounds may wait out the deadline
    # before the liveliness token is gone); the others kept commanding.
    assert 80 <= res["runtime"]["missed_commands"] <= 80 + 6
    step = np.linalg.norm(np.diff(traj[:, 2], axis=0), axis=1)
    assert step[-20:].max() < 1e-6  # braked to a standstill
    others = [0, 1, 3, 4, 5]
    assert np.linalg.norm(traj[120, others] - traj[40, others], axis=-1).max() > 0.05  # moving on
    assert processes_mentioning(str(tmp_path / "spec.json")) == []


def test_a_bad_fault_plan_is_refused_naming_the_field():
    from agent.errors import ConfigError

    with pytest.raises(ConfigError, match=r"faults\[0\]: robots"):
        RunSpec(Scenario(6, 2), 10, "p.pt", faults=({"kind": "kill", "at_tick": 1, "robots": [9]},))
