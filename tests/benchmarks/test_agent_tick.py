"""The agent-tick benchmark times both paths of a lockstep round on the same messages, and
the two paths send the same commands."""

import json
import sys

from agent import messages as m
from benchmarks import agent_tick


def test_both_paths_are_timed_on_rounds_that_complete_and_send_alike(tmp_path, monkeypatch):
    out = tmp_path / "agent_tick.json"
    argv = ["agent_tick", "--peers", "3", "--ticks", "20", "--out", str(out)]
    monkeypatch.setattr(sys, "argv", argv)
    agent_tick.main()  # exits if the paths' commands differ or a round did not complete
    doc = json.loads(out.read_text())
    assert [(r["peers"], r["path"]) for r in doc["rows"]] == [(3, "general"), (3, "lane")]
    for row in doc["rows"]:
        assert 0 < row["hot_pose_us"] < row["hot_tick_us"] and row["cold_bundle_us"] > 0
    assert set(doc["lane_over_general"]["3_peers"]) == {"hot", "cold"}
    # With and without numba's dispatch: both lanes timed (it exits if their commands differ).
    (row,) = doc["dispatch"]
    assert row["peers"] == 3 and row["dispatched_tick_us"] > 0 and row["direct_tick_us"] > 0


def test_the_paths_send_the_commands_of_a_real_step():
    rounds = agent_tick.messages(4, 6)
    sent = {}
    for loop in (agent_tick.GeneralAgent, agent_tick.LockstepAgent):
        agent, session = agent_tick.agent(loop)
        agent_tick.time_callbacks(session, rounds, None)
        sent[loop] = agent_tick.commands(session)
        assert (agent.lane is None) == (loop is agent_tick.GeneralAgent)
    general, lane = sent.values()
    assert general == lane and [tick for tick, _ in lane] == list(range(6))
    # The command of robot 0's own step from the messages of tick 0.
    pose, bundle = rounds[0]
    mocap, _ = m.decode(pose, "mocap", dim=2)
    core = agent_tick.agent(agent_tick.GeneralAgent)[0].core
    _, peers, _ = m.decode_rx_batch(bundle, 0, *core.tx_shape)
    assert lane[0][1] == core.step(mocap.pos, mocap.vel, peers).tolist()
