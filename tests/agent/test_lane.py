"""The lockstep lane (agent.lane): the compiled path of a round's common case sends what the
general path sends, byte for byte but the stamps, and leaves every other message to it."""

import dataclasses
import time

import numpy as np
import pytest

from agent import messages as m
from agent import policy as policy_mod
from agent.core import AgentCore
from agent.keys import Keys
from agent.lane import LockstepLane
from agent.lockstep import LockstepAgent
from agent.loop import LoopSettings
from agent.realtime import RealtimeAgent
from tests.offline import OfflineSession


class _General(LockstepAgent):
    uses_lane = False


def _policy(dim: int, relay: bool):
    pol = policy_mod.load(policy_mod.shipped_path(dim), dim=dim)
    if relay:
        return pol
    mf = dataclasses.replace(pol.manifest, group_relay=False)
    n_in = (mf.exchanges + 1) * mf.n_features  # the shipped one's inputs without the relay
    return dataclasses.replace(
        pol,
        manifest=mf,
        in_scale=pol.in_scale[:n_in],
        w1=pol.w1[:, :n_in],
        w_lin=pol.w_lin[:, :n_in],
    )


def _agent(loop, pol, n_groups: int):
    session = OfflineSession()
    core = AgentCore(0, 1, n_groups, pol, 5.0, 10.0, 12.0)
    agent = loop(core, session, Keys("lane"), LoopSettings(dt_s=0.05, wait_s=60.0))
    agent.seq = 1000  # both agents number their messages alike
    r = agent.round
    r.tick, r.phase, r.max_ticks = 0, "pose", None
    return agent, session


def _decoded(out: list, dim: int) -> list:
    """What was sent, decoded, the stamps left out (they are the send times)."""
    seen = []
    for kind, payload in out:
        message, why = m.decode(payload, kind, dim=dim)
        assert message is not None, why
        h = message.header
        if kind == "status":
            seen.append((kind, h.sender, h.tick, h.seq, message.state, message.counters))
            continue
        arrays = [v for v in dataclasses.astuple(message)[1:] if isinstance(v, np.ndarray)]
        seen.append((kind, h.sender, h.tick, h.seq, [a.tolist() for a in arrays]))
    return seen


class _Swarm:
    """Peers and poses of a run, and each tick's messages to robot 0, some of them odd."""

    def __init__(self, pol, n_groups: int, dim: int, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.dim, self.n_groups = dim, n_groups
        self.peers = [
            AgentCore(j, j % n_groups, n_groups, pol, 5.0, 10.0, 12.0) for j in range(1, 13)
        ]
        self.peer_seq = {p.robot_id: 10 for p in self.peers}

    def pose(self, t: int, seq: int, vel: bool = True, sender: int = m.COORDINATOR) -> bytes:
        pos = self.rng.uniform(-2, 2, self.dim)
        v = self.rng.normal(size=self.dim) if vel else None
        return m.encode(m.Mocap(m.Header(sender, t, 1.0 + t, seq), pos, v))

    def bundle(self, t: int, replay: bool = False, nan: bool = False, tick=None) -> bytes:
        txs = []
        for n, p in enumerate(self.peers):
            self.peer_seq[p.robot_id] += 1
            seq = self.peer_seq[p.robot_id] - (5 if replay and n == 3 else 0)
            pos = self.rng.uniform(-6, 6, self.dim)
            vel = np.full(self.dim, np.nan) if nan and n == 5 else self.rng.normal(size=self.dim)
            blocks, group_blocks = p.outgoing()
            p.step(pos, vel if not nan or n != 5 else np.zeros(self.dim), [])
            head = m.Header(p.robot_id, t, 2.0 + t, seq)
            txs.append(m.encode(m.Tx(head, p.group, pos, vel, blocks, group_blocks)))
        rx = m.Rx(m.Header(m.RADIO, t if tick is None else tick, 3.0 + t, 100 + t), tuple(txs))
        return m.encode(rx)


def _script(swarm: _Swarm, ticks: int):
    """(callback, payload) in the order they reach robot 0: each tick its pose, then its
    bundle, with a replayed pose, a pose without velocity, one from a robot, a replayed peer,
    a record with NaN, a bundle of another tick, one with a byte too many and a round whose
    bundle never comes. The replays and drops are counted; the bundle of another tick is
    filed under its own tick, never used."""
    for t in range(ticks):
        if t == 26:
            yield "mocap", swarm.pose(t, 500 + t, sender=3)  # not the coordinator's
        if t == 5:
            yield "mocap", swarm.pose(t, 400)  # a replay: a sequence number used before
        yield "mocap", swarm.pose(t, 500 + t, vel=t != 8)
        if t == 20:
            continue  # the bundle is lost: the next pose ends the round
        if t == 17:
            yield "rx", swarm.bundle(t, tick=t - 1)
        bundle = swarm.bundle(t, replay=t == 11, nan=t == 14)
        yield "rx", bundle + (b"\0" if t == 23 else b"")
        if t == 23:
            yield "rx", bundle


@pytest.mark.parametrize("dim,relay", [(2, True), (3, True), (2, False)])
def test_the_lane_sends_what_the_general_path_sends_and_leaves_it_the_odd_messages(dim, relay):
    pol, n_groups = _policy(dim, relay), 4
    lane_agent, lane_session = _agent(LockstepAgent, pol, n_groups)
    general, general_session = _agent(_General, pol, n_groups)
    assert isinstance(lane_agent.lane, LockstepLane) and general.lane is None
    taken = {"pose": 0, "bundle": 0}
    for name in taken:  # count what the lane takes
        method = getattr(lane_agent.lane, name)

        def counted(*args, method=method, name=name):
            ok = method(*args)
            taken[name] += ok
            return ok

        setattr(lane_agent.lane, name, counted)
    swarm = _Swarm(pol, n_groups, dim, seed=dim)
    ticks = 40
    for topic, payload in _script(swarm, ticks):
        for session in (lane_session, general_session):
            session.deliver(topic, payload)
    assert _decoded(lane_session.sent, dim) == _decoded(general_session.sent, dim)
    assert lane_agent.counters == general.counters
    counted = {k: lane_agent.counters.get(k) for k in ("replayed", "dropped", "late_rounds")}
    assert counted == {"replayed": 2, "dropped": 3, "late_rounds": 1}
    assert lane_agent.guard.seen() == general.guard.seen()
    np.testing.assert_array_equal(lane_agent.core.blocks, general.core.blocks)
    assert lane_agent.round.tick == general.round.tick == ticks
    # The lane took all but the odd ones: of the poses, tick 8's (no velocity); of the
    # bundles, tick 0's (the replay guard's table grows first), 11's, 14's, 20's (lost) and
    # 23's with a byte too many (the good one that follows it it took).
    assert taken == {"pose": ticks - 1, "bundle": ticks - 5}
    cmds = [p for kind, p in lane_session.sent if kind == "cmd"]
    # not all alike (a command at the clip bound ±a_max repeats, the others differ)
    assert len(cmds) == ticks - 1 and len({p[40:] for p in cmds}) > ticks // 4


def _lane(dim: int = 2):
    pol = policy_mod.load(policy_mod.shipped_path(dim), dim=dim)
    core = AgentCore(0, 1, 4, pol, 5.0, 10.0, 12.0)
    return LockstepLane(core, m.SeqGuard())


def test_the_lane_takes_a_pose_only_if_the_decoder_takes_it_whole_as_the_rounds():
    lane = _lane()
    rng = np.random.default_rng(3)
    good = m.encode(m.Mocap(m.Header(m.COORDINATOR, 7, 1.5, 40), np.array([1.0, 2.0]), np.ones(2)))
    took = 0
    for trial in range(3000):
        raw = bytearray(good)
        for _ in range(rng.integers(0, 3)):
            raw[rng.integers(0, len(raw))] = rng.integers(0, 256)
        decoded, _ = m.decode(bytes(raw), "mocap", sender=m.COORDINATOR, dim=2)
        whole = decoded is not None and decoded.vel is not None and decoded.header.tick == 7
        lane.guard.services[:] = -1  # nothing accepted yet
        ok = lane.pose(bytes(raw), 7, 0.25, 9)
        assert ok == whole, (trial, bytes(raw))
        if ok:
            took += 1
            assert lane.guard.services[-m.COORDINATOR - 1] == decoded.header.seq
            np.testing.assert_array_equal(lane.pos, decoded.pos)
            np.testing.assert_array_equal(lane.vel, decoded.vel)
            tx, _ = m.decode(bytes(lane.tx), "tx", dim=2)
            assert tx.header == m.Header(0, 7, 0.25, 9) and tx.group == 1
            np.testing.assert_array_equal(tx.pos, decoded.pos)
        else:
            assert (lane.guard.services == -1).all()  # nothing changed
    assert took > 500  # the unharmed and the harmless changes
    lane.guard.services[-m.COORDINATOR - 1] = 40
    assert not lane.pose(good, 7, 0.25, 9)  # a replay
    assert not lane.pose(good, 8, 0.25, 9)  # another tick's


def test_the_lane_takes_a_bundle_only_if_the_decoder_takes_it_whole_and_steps_as_the_core():
    lane = _lane()
    pol = lane.core.policy
    reference = AgentCore(0, 1, 4, pol, 5.0, 10.0, 12.0)
    swarm = _Swarm(pol, 4, 2, seed=5)
    good = swarm.bundle(9)
    shape = lane.core.tx_shape
    rng = np.random.default_rng(4)
    pos, vel = np.array([0.5, -0.5]), np.array([0.1, 0.2])
    start = 40 + 4 * 12  # the bundle's header and lengths, then its 12 records
    size = (len(good) - start) // 12
    took = 0
    for trial in range(1500):
        raw = bytearray(good)
        for _ in range(rng.integers(0, 3)):
            raw[rng.integers(0, len(raw))] = rng.integers(0, 256)
        raw = bytes(raw)
        header, peers, drops = m.decode_rx_batch(raw, 9, *shape, oldest_tick=7)
        whole = header is not None and header.tick == 9 and not drops and len(peers.ids) == 12
        # The two bytes after the schema (the bundle's flags, each record's reserved ones) the
        # decoder does not read; the compiled checks want them zero, and leave the rest to it.
        pads = [raw[6:8]] + [raw[at + 6 : at + 8] for at in range(start, len(raw), size)]
        whole = whole and set(pads) == {bytes(2)}
        # Robots' ids beyond the replay guard's table: the general path grows it first.
        whole = whole and peers.ids.max() < m.SeqGuard.TABLE_IDS
        lane.guard.table = np.full(m.SeqGuard.TABLE_IDS, -1, dtype=np.int64)
        lane.guard.services[:] = -1
        lane.core.reset()
        ok = lane.bundle(raw, 9, 7, pos, vel, 0.5, 77)
        assert ok == whole, trial
        if not ok:
            assert (lane.guard.table == -1).all() and not lane.core.blocks.any()
            continue
        took += 1
        reference.reset()
        u = reference.step(pos, vel, peers)
        np.testing.assert_array_equal(lane.accel, u)
        np.testing.assert_array_equal(lane.core.blocks, reference.blocks)
        np.testing.assert_array_equal(lane.core.group_blocks, reference.group_blocks)
        cmd, _ = m.decode(bytes(lane.cmd), "cmd", dim=2)
        assert cmd.header == m.Header(0, 9, 0.5, 77)
        np.testing.assert_array_equal(cmd.accel, u)
        assert lane.guard.seen() == {
            m.RADIO: header.seq,
            **dict(zip(peers.ids.tolist(), peers.seqs.tolist(), strict=True)),
        }
    assert took > 300


class _GeneralRealtime(RealtimeAgent):
    uses_lane = False


def test_a_realtime_agent_with_the_lane_steps_and_broadcasts_as_without_it():
    pol = _policy(2, True)
    agents = []
    for loop in (RealtimeAgent, _GeneralRealtime):
        session = OfflineSession()
        core = AgentCore(0, 1, 4, pol, 5.0, 10.0, 12.0)
        agent = loop(core, session, Keys("lane"), LoopSettings(dt_s=0.05, wait_s=5.0))
        r = agent.round
        r.phase, r.max_ticks, r.last_pose_at = "running", None, time.monotonic()
        agents.append((agent, session))
    lane_of = agents[0][0].lane
    assert lane_of is not None and agents[1][0].lane is None
    taken, pose_of = [], lane_of.pose
    lane_of.pose = lambda *args: taken.append(pose_of(*args)) or taken[-1]
    swarm = _Swarm(pol, 4, 2, seed=9)
    for t in range(30):
        now = time.monotonic()
        txs = []
        for p in swarm.peers:  # fresh tx of the peers, each stamped now
            blocks, group_blocks = p.outgoing()
            pos, vel = swarm.rng.uniform(-6, 6, 2), swarm.rng.normal(size=2)
            head = m.Header(p.robot_id, t, now, 10 + t)
            txs.append(m.encode(m.Tx(head, p.group, pos, vel, blocks, group_blocks)))
        bundle = m.encode(m.Rx(m.Header(m.RADIO, t, now, 100 + t), tuple(txs)))
        pose = swarm.pose(t, 500 + t, vel=t != 6)  # one without velocity: the general path
        for _, session in agents:
            session.deliver("rx", bundle)
            session.deliver("mocap", pose)
    for agent, _ in agents:
        agent._broadcast_due(float("inf"), force=True)  # the last tx

    def sent(session):
        out = {"tx": [], "cmd": []}
        for kind, payload in session.sent:
            if kind in out:
                message, why = m.decode(payload, kind, dim=2)
                assert message is not None, why
                arrays = [
                    v.tolist()
                    for v in dataclasses.astuple(message)[1:]
                    if isinstance(v, np.ndarray)
                ]
                out[kind].append((message.header.tick, message.header.seq, arrays))
        return out

    lane, general = (sent(session) for _, session in agents)
    for kind in ("tx", "cmd"):
        assert [(t, a) for t, _, a in lane[kind]] == [(t, a) for t, _, a in general[kind]]
        seqs = [q for _, q, _ in lane[kind]]
        assert seqs == sorted(set(seqs))  # each topic's numbers go up
    assert len(lane["cmd"]) == 30 and len(lane["tx"]) == 30
    assert agents[0][0].counters == agents[1][0].counters
    assert taken.count(True) == 29  # all but the pose without velocity


def test_an_error_in_the_lanes_callback_ends_the_loop_with_it():
    """The lane runs in the Zenoh callback itself: an error there must end the agent's loop
    with it (as on the general path), not vanish on Zenoh's thread or leave the round hung."""
    pol, n_groups = _policy(2, True), 4
    agent, session = _agent(LockstepAgent, pol, n_groups)
    swarm = _Swarm(pol, n_groups, 2, seed=5)

    def broken(*args):
        raise ValueError("bundle: a broken lane")

    agent.lane.bundle = broken
    session.deliver("mocap", swarm.pose(0, 500))
    assert agent.round.phase == "bundle"  # the pose went through the lane
    session.deliver("rx", swarm.bundle(0))
    assert agent.round.phase == "done" and str(agent.round.failed) == "bundle: a broken lane"
    assert agent.wake.is_set()  # the loop's thread is told
    assert not [kind for kind, _ in session.sent if kind == "cmd"]
