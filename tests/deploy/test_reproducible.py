"""A lockstep run with a planned fault of every kind, launched twice from its swarm file, gives
the same trajectory to the bit (slow: `make test` runs it)."""

import numpy as np
import pytest

from deploy.launch import launch
from deploy.swarmfile import load_spec

from .test_launch import processes_mentioning, spec12

pytestmark = pytest.mark.slow

EVERY_KIND = (
    {"kind": "radio_loss", "at_tick": 0, "rate": 0.3},
    {"kind": "freeze", "at_tick": 20, "until_tick": 32, "robots": [5]},
    {"kind": "mocap_dropout", "at_tick": 36, "until_tick": 46, "robots": [2]},
    {"kind": "restart", "at_tick": 50, "until_tick": 56, "robots": [4]},
    {"kind": "radio_partition", "at_tick": 60, "until_tick": 75, "robots": [0, 1, 2, 3, 4, 5]},
    {"kind": "radio_delay", "at_tick": 78, "until_tick": 90, "ticks": 2},
    {"kind": "mocap_noise", "at_tick": 92, "until_tick": 104, "noise_m": 0.05},
    {"kind": "clock_stall", "at_tick": 106, "stall_s": 0.6},
    {"kind": "kill", "at_tick": 110, "robots": [11]},
    {"kind": "mocap_dropout", "at_tick": 114, "until_tick": 118},  # every robot
)


def test_a_planned_fault_of_every_kind_reproduces_to_the_bit(tmp_path):
    # A deadline far above any round's time: only the plan decides who is waited for.
    spec = spec12(130, wait_s=2.0, faults=EVERY_KIND)
    first = launch(spec, tmp_path / "first", progress=False, plots=False)
    # Again from the swarm file the first run wrote, as a user would.
    again = load_spec(tmp_path / "first" / "swarm.toml")
    second = launch(again, tmp_path / "second", progress=False, plots=False)
    for res in (first, second):
        rt = res["runtime"]
        # The plan decides whom a round waits for: none waits out its deadline.
        assert rt["rounds_at_deadline"] == 0 and rt["radio"]["waited_out"] == 0
        assert rt["missed_by_robot"][5] == 12 + 4 and rt["missed_by_robot"][2] == 10 + 4
        assert rt["missed_by_robot"][4] == 6 + 4 and rt["missed_by_robot"][11] == 20
    a = np.load(tmp_path / "first" / "trajectory.npz")["trajectory"]
    b = np.load(tmp_path / "second" / "trajectory.npz")["trajectory"]
    assert a.shape == b.shape == (131, 12, 2)
    apart = np.abs(a - b).max(axis=(1, 2))
    assert not apart.any(), f"apart by {apart.max():.3g} m from tick {np.flatnonzero(apart)[0]}"
    assert first["runtime"]["missed_by_robot"] == second["runtime"]["missed_by_robot"]
    assert processes_mentioning(str(tmp_path)) == []
