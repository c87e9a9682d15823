"""The onboard loop over real Zenoh on loopback: an agent whose mocap stops brakes in time."""

import contextlib
import threading
import time

import msgpack
import numpy as np
import pytest
import zenoh

from agent import inbox as inbox_mod
from agent import loop
from agent import messages as m
from agent import policy as policy_mod
from agent.core import AgentCore, Peer
from agent.errors import ConfigError
from agent.keys import Keys
from agent.lockstep import LockstepAgent
from agent.loop import LoopSettings
from agent.realtime import RealtimeAgent
from agent.transport import ZenohSettings, free_tcp_port, open_session


@contextlib.contextmanager
def _agent_on_loopback(
    loop, keys: Keys, listen: dict, max_ticks: int, dt_s: float = 0.05, **settings
):
    """Robot 0's agent on a loopback router, its loop running on a thread, beside a world
    session that hears `listen` ({topic: callback}, robot 0's topics). Yields `send(t, vel)`
    (robot 0's pose of tick t, at x = 0.1 t, and an empty bundle) and the loop's thread; on the
    way out the loop is stopped, joined and closed. settings: more LoopSettings."""
    port = free_tcp_port()
    pol = policy_mod.load(policy_mod.shipped_path(2), dim=2)
    with (
        open_session(ZenohSettings.loopback_router(port)),
        open_session(ZenohSettings.loopback_client(port)) as world,
        open_session(ZenohSettings.loopback_client(port)) as onboard,
    ):
        for topic, callback in listen.items():
            world.declare_subscriber(keys.robot(topic, 0), callback)
        mocap = world.declare_publisher(keys.robot("mocap", 0))
        rx = world.declare_publisher(keys.robot("rx", 0))
        core = AgentCore(0, 0, 5, pol, 5.0, 10.0, 12.0)
        agent = loop(
            core, onboard, keys, LoopSettings(dt_s=dt_s, wait_s=2.0, rate_hz=1 / dt_s, **settings)
        )
        runner = threading.Thread(target=agent.run, kwargs={"max_ticks": max_ticks}, daemon=True)
        runner.start()
        time.sleep(0.5)  # let the subscriptions reach the router

        def send(t: int, vel: np.ndarray) -> None:
            h = m.Header(m.COORDINATOR, t, time.monotonic(), t + 1)
            mocap.put(m.encode(m.Mocap(h, np.array([0.1 * t, 0.0]), vel)))
            rx.put(m.encode(m.Rx(m.Header(m.RADIO, t, time.monotonic(), t + 1), ())))

        try:
            yield send, runner
        finally:
            agent.stop.set()
            runner.join(timeout=5.0)
            agent.close()


@pytest.mark.parametrize("loop", [LockstepAgent, RealtimeAgent])
def test_an_agent_whose_mocap_stops_brakes_within_three_periods(loop):
    keys, dt = Keys("wd"), 0.05
    cmds: list[tuple[float, m.Cmd]] = []
    statuses: list[m.Status] = []

    def on_cmd(sample):
        cmd, _ = m.decode(bytes(sample.payload.to_bytes()), "cmd", sender=0, dim=2)
        cmds.append((time.monotonic(), cmd))

    def on_status(sample):
        status, _ = m.decode(bytes(sample.payload.to_bytes()), "status", sender=0)
        statuses.append(status)

    listen = {"cmd": on_cmd, "status": on_status}
    with _agent_on_loopback(loop, keys, listen, max_ticks=50, dt_s=dt) as (send, runner):
        vel = np.array([0.4, -0.2])
        for t in range(5):  # five good ticks, then the mocap stops
            send(t, vel)
            _wait(lambda t=t: len(cmds) > t, timeout_s=2.0)
        last_pose = time.monotonic()
        _wait(lambda: any(s and s.state == "braking" for s in statuses), timeout_s=2.0)
    assert not runner.is_alive()
    assert [c.header.tick for _, c in cmds[:5]] == [0, 1, 2, 3, 4]
    brakes = [(at, c) for at, c in cmds[5:] if c is not None and c.header.tick == 5]
    assert brakes, "no braking command after the mocap stopped"
    at, brake = brakes[0]
    assert at - last_pose <= 3 * dt + 0.1  # within three periods (+ scheduling slack)
    np.testing.assert_allclose(brake.accel, np.clip(-vel / dt, -1, 1))  # decelerates
    assert any(s.state == "braking" and s.counters["watchdog"] == 1 for s in statuses if s)


def test_a_realtime_agent_braking_blind_brings_its_robot_to_a_standstill():
    """With no pose, the realtime watchdog brakes from where the robot has got to (its last
    velocity, moved on by the last command for the periods it stood) until it reckons the
    robot stopped, then sends nothing more. It used to brake from the last velocity measured
    every period without end, pushing the robot on past the standstill faster and faster."""
    keys, dt = Keys("blind"), 0.05
    cmds: list[m.Cmd] = []

    def on_cmd(sample):
        cmds.append(m.decode(bytes(sample.payload.to_bytes()), "cmd", sender=0, dim=2)[0])

    with _agent_on_loopback(RealtimeAgent, keys, {"cmd": on_cmd}, max_ticks=50, dt_s=dt) as (
        send,
        _,
    ):
        vel = np.array([0.4, -0.2])
        for t in range(5):  # five good ticks, then the mocap stops
            send(t, vel)
            _wait(lambda t=t: len(cmds) > t, timeout_s=2.0)
            time.sleep(dt)
        time.sleep(30 * dt)  # 0.4 m/s takes 8 periods to stop at 1 m/s²
        heard = len(cmds)
        time.sleep(10 * dt)
        assert len(cmds) == heard  # at a standstill: nothing more
    last = cmds[4].accel
    brakes = [c.accel for c in cmds[5:]]
    assert all(c.header.tick == 5 for c in cmds[5:]) and 5 <= len(brakes) <= 13
    assert np.abs(np.array(brakes)).max() <= 1.0  # within a_max
    # What the brakes take off is the velocity the robot had when they began: stopped.
    # (The watchdog fires 3 periods after the last pose, or a little later on a busy host.)
    left = [vel + stood * last * dt + np.sum(brakes, axis=0) * dt for stood in (3, 4, 5)]
    assert min(np.abs(v).max() for v in left) < 1e-9


@pytest.mark.parametrize("loop", [LockstepAgent, RealtimeAgent])
def test_the_round_messages_are_never_dropped(loop):
    """tx and cmd go with congestion control BLOCK on either clock: Zenoh's default, DROP,
    loses messages in a burst, and a lost one holds a lockstep round to its deadline."""
    heard: dict[str, list] = {"tx": [], "cmd": []}

    def recorder(kind: str):
        return lambda s: heard[kind].append(s.congestion_control)

    listen = {kind: recorder(kind) for kind in heard}
    with _agent_on_loopback(loop, Keys("qos"), listen, max_ticks=3) as (send, runner):
        for t in range(3):
            send(t, np.zeros(2))
            assert _wait(lambda t=t: len(heard["cmd"]) > t and len(heard["tx"]) > t)
    assert not runner.is_alive()
    for kind, qos in heard.items():
        assert qos and all(cc == zenoh.CongestionControl.BLOCK for cc in qos), kind


@pytest.mark.parametrize("loop", [LockstepAgent, RealtimeAgent])
def test_the_kalman_filter_coasts_over_the_ticks_a_mocap_dropout_lost(loop):
    """Positions only, 2 m/s along x; ticks 10-14 never come. The broadcast velocity at tick
    15 stays 2 m/s: the filter predicted over the lost ticks (read as one period's motion,
    the jump gives 7.8 m/s)."""
    told: dict[int, np.ndarray] = {}

    def on_tx(sample):
        tx, _ = m.decode(bytes(sample.payload.to_bytes()), "tx", sender=0, dim=2)
        told[tx.header.tick] = tx.vel

    listen = {"tx": on_tx}
    with _agent_on_loopback(loop, Keys("kf"), listen, 20, estimator="kalman") as (send, _):
        for t in [*range(10), 15, 16]:
            send(t, None)
            assert _wait(lambda t=t: t in told)
    assert told[9][0] == pytest.approx(2.0, abs=0.05)
    assert told[15][0] == pytest.approx(2.0, abs=0.05) and told[16][0] == pytest.approx(
        2.0, abs=0.05
    )


@pytest.mark.parametrize(
    "payload",
    [
        b"",
        b"\xc1",
        b"\x93\x01\x02",
        msgpack.packb({"t": -1}),
        msgpack.packb({"t": True}),
        msgpack.packb({"t": "7"}),
        msgpack.packb([7]),
        b"\xde\xff\xff",
    ],
)
def test_the_tick_peek_drops_garbage(payload):
    assert inbox_mod.peek_tick(payload) is None


def test_the_tick_peek_reads_any_message_and_a_big_bundle():
    header = m.Header(m.RADIO, 41, 1.0, 2)
    bundle = m.encode(m.Rx(header, tuple(bytes(800) for _ in range(90))))
    assert inbox_mod.peek_tick(bundle) == 41
    assert inbox_mod.peek_tick(m.encode(m.Cmd(header, np.zeros(2)))) == 41


class _Sample:
    """What a Zenoh sample offers the callbacks: its key and its payload's bytes."""

    def __init__(self, key: str, payload: bytes):
        self.key_expr = key

        class _Bytes:
            def to_bytes(self, data=payload):
                return data

        self.payload = _Bytes()


def test_latest_by_sender_wakes_its_loop_once_enough_senders_spoke():
    keys = Keys("t")
    latest = inbox_mod.LatestBySender(keys, "tx")
    latest.on_sample(_Sample(keys.robot("tx", 0), b"old"))  # before the wait: not counted
    since = time.monotonic()

    def speak():
        time.sleep(0.05)
        for robot in (0, 1, 1, 2):  # robot 1 twice: one sender
            latest.on_sample(_Sample(keys.robot("tx", robot), b"new"))

    threading.Thread(target=speak).start()
    started = time.monotonic()
    latest.wait_count_since(since, 3, timeout_s=5.0)
    assert 0.04 < time.monotonic() - started < 1.0  # woken by the third sender, not the timeout
    assert set(latest.fresh(10.0)) == {0, 1, 2}
    started = time.monotonic()
    latest.wait_count_since(time.monotonic(), 1, timeout_s=0.1)  # nobody speaks
    assert time.monotonic() - started >= 0.1


@pytest.mark.parametrize("warmup", [-1.0, float("nan")])
def test_a_negative_warm_up_is_refused(warmup):
    with pytest.raises(ConfigError, match="warmup_s"):
        LoopSettings(warmup_s=warmup)


@pytest.mark.parametrize("phase", [-0.1, 0.5, float("nan")])
def test_a_tx_phase_outside_the_period_is_refused(phase):
    with pytest.raises(ConfigError, match="tx_phase"):
        LoopSettings(tx_phase=phase)


class _Recorder:
    """A publisher that keeps what it was given."""

    def __init__(self, kind: str) -> None:
        self.kind, self.sent, self.at = kind, [], []

    def put(self, payload: bytes) -> None:
        self.sent.append(m.decode(payload, self.kind, dim=2)[0])
        self.at.append(time.monotonic())


def _driven_agent(wait_s: float = 5.0, loop=LockstepAgent, **settings):
    """An agent on a session of its own, its messages handed to it as its Zenoh callbacks
    would hand them (box, then _advance_guarded), its output recorded."""
    pol = policy_mod.load(policy_mod.shipped_path(2), dim=2)
    session = open_session(ZenohSettings(mode="peer"))
    core = AgentCore(0, 0, 5, pol, 5.0, 10.0, 12.0)
    agent = loop(core, session, Keys("ev"), LoopSettings(dt_s=0.05, wait_s=wait_s, **settings))
    agent.pub_tx, agent.pub_cmd, agent.pub_status = (
        _Recorder("tx"),
        _Recorder("cmd"),
        _Recorder("status"),
    )

    def pose(t: int, age_s: float = 0.0) -> None:
        h = m.Header(m.COORDINATOR, t, time.monotonic() - age_s, t + 1)
        agent.mocap.put(t, m.encode(m.Mocap(h, np.array([0.1 * t, 0.0]), np.zeros(2))))
        agent._advance_guarded()

    def bundle(t: int) -> None:
        h = m.Header(m.RADIO, t, time.monotonic(), t + 1)
        agent.rx.put(t, m.encode(m.Rx(h, ())))
        agent._advance_guarded()

    return agent, session, pose, bundle


def _running(agent, max_ticks: int) -> threading.Thread:
    """The agent's loop on a thread of its own, started."""
    runner = threading.Thread(target=agent.run, kwargs={"max_ticks": max_ticks}, daemon=True)
    runner.start()
    return runner


def _wait(predicate, timeout_s: float = 3.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not predicate() and time.monotonic() < deadline:
        time.sleep(0.005)
    return predicate()


def test_the_callbacks_drive_a_lockstep_round_and_the_loop_keeps_its_deadline():
    agent, session, pose, bundle = _driven_agent(wait_s=0.3)
    with session:
        pose(0)  # before the loop has begun: kept, not acted on
        assert agent.pub_tx.sent == []
        runner = _running(agent, max_ticks=3)
        assert _wait(lambda: len(agent.pub_tx.sent) == 1)  # the loop takes the waiting pose
        bundle(0)  # the bundle's callback sends the command
        assert [c.header.tick for c in agent.pub_cmd.sent] == [0]
        pose(1)
        pose(2)  # the next pose while the bundle of 1 is awaited: round 1 is given up
        assert agent.counters["late_rounds"] == 1
        assert [t.header.tick for t in agent.pub_tx.sent] == [0, 1, 2]
        # No bundle for tick 2: the loop commands from no peers at the round's deadline.
        sent_at = time.monotonic()
        assert _wait(lambda: len(agent.pub_cmd.sent) == 2)
        assert 0.3 - 0.05 <= time.monotonic() - sent_at <= 0.3 + 0.3 + 0.2  # wait_s + a slice
        runner.join(timeout=3.0)
        assert not runner.is_alive()  # tick 3 = max_ticks: the loop has ended
        assert [c.header.tick for c in agent.pub_cmd.sent] == [0, 2]
        pose(3)
        bundle(3)  # nothing is said after the loop ended
        assert len(agent.pub_tx.sent) == 3 and len(agent.pub_cmd.sent) == 2


def test_the_pose_drives_a_realtime_step_and_the_loop_sends_the_broadcast_later():
    """Realtime: the pose's callback steps and commands at once; the broadcast of that pose
    goes tx_phase of a period after the pose's stamp, from the thread of `run`; a bundle is
    decoded on its own callback, before the next pose."""
    agent, session, pose, bundle = _driven_agent(
        loop=RealtimeAgent, rate_hz=20.0, tx_phase=0.25, warmup_s=0.0
    )
    with session:
        pose(0)  # before the loop has begun: kept, not acted on
        assert agent.pub_cmd.sent == []
        runner = _running(agent, max_ticks=4)
        assert _wait(lambda: len(agent.pub_cmd.sent) == 1)  # the loop takes the waiting pose
        assert _wait(lambda: len(agent.pub_tx.sent) == 1)
        bundle(0)
        assert agent.bundle_tick == 0  # decoded on the bundle's callback
        before = time.monotonic()
        pose(1)  # the step runs on the pose's callback: its command is out when it returns
        assert [c.header.tick for c in agent.pub_cmd.sent] == [0, 1]
        assert len(agent.pub_tx.sent) == 1  # not yet: it waits for its time
        assert _wait(lambda: len(agent.pub_tx.sent) == 2)
        # A quarter of the 50 ms period after the pose's stamp (up to TX_SLACK_S early).
        assert 0.0125 - 0.0015 <= agent.pub_tx.at[1] - before <= 0.0125 + 0.1
        pose(2, age_s=0.03)  # a pose met late, past its broadcast's time: it goes at once
        assert [t.header.tick for t in agent.pub_tx.sent] == [0, 1, 2]
        pose(3)  # the last tick: its broadcast goes at once and the loop ends
        assert [t.header.tick for t in agent.pub_tx.sent] == [0, 1, 2, 3]
        runner.join(timeout=3.0)
        assert not runner.is_alive()
        pose(4)  # nothing is said after the loop ended
        assert len(agent.pub_cmd.sent) == 4 and len(agent.pub_tx.sent) == 4
        assert agent.counters["ticks"] == 4 and agent.counters["watchdog"] == 0


def test_a_realtime_step_uses_the_peers_fresh_enough_and_counts_the_stale_ones():
    """Realtime: a peer's tx older than max_peer_age_ticks periods when the pose comes is
    left out of the step and counted as stale; the fresh ones are used, and their ages
    sampled."""
    agent, session, pose, _ = _driven_agent(loop=RealtimeAgent, rate_hz=20.0, warmup_s=0.0)
    pol = agent.core.policy
    peers = {j: AgentCore(j, 0, 5, pol, 5.0, 10.0, 12.0) for j in (1, 2)}

    def bundle(t: int, ages_s: dict[int, float]) -> None:
        now, records = time.monotonic(), []
        for j, age_s in ages_s.items():
            blocks, groups = peers[j].outgoing()
            h = m.Header(j, t, now - age_s, t + 1)
            tx = m.Tx(h, 0, np.array([1.0 * j, 0.0]), np.zeros(2), blocks, groups)
            records.append(m.encode(tx))
        agent.rx.put(t, m.encode(m.Rx(m.Header(m.RADIO, t, now, t + 1), tuple(records))))
        agent._advance_guarded()

    with session:
        runner = _running(agent, max_ticks=3)
        pose(0)
        assert _wait(lambda: len(agent.pub_cmd.sent) == 1)
        max_age_s = agent.settings.max_peer_age_ticks / 20.0  # 0.15 s
        bundle(0, {1: 0.01, 2: max_age_s + 0.05})  # robot 2's is too old
        pose(1)
        assert agent.samples["peers_per_step"][-1] == 1
        assert agent.counters["stale"] == 1
        assert 0.0 < agent.samples["peer_age_ms"][-1] < max_age_s * 1e3
        bundle(1, {1: 0.02, 2: 0.01})  # both fresh: both used, nothing more counted
        pose(2)
        assert agent.samples["peers_per_step"][-1] == 2
        assert agent.counters["stale"] == 1
        assert len(agent.samples["peer_age_ms"]) == 3
        runner.join(timeout=3.0)
        assert not runner.is_alive()


@pytest.mark.parametrize("loop", [LockstepAgent, RealtimeAgent])
def test_an_error_on_a_callbacks_thread_ends_the_loop_with_it(loop):
    agent, session, pose, bundle = _driven_agent(loop=loop)
    errors = []

    def broken_step(*args):
        raise ValueError("step: a broken policy")

    agent.core.step = broken_step

    def run():
        try:
            agent.run(max_ticks=10)
        except ValueError as exc:
            errors.append(exc)

    with session:
        runner = threading.Thread(target=run, daemon=True)
        runner.start()
        time.sleep(0.05)
        pose(0)  # realtime: the step raises on the pose's callback
        bundle(0)  # lockstep: on the bundle's
        runner.join(timeout=2.0)
        assert not runner.is_alive(), "the loop hung after a callback failed"
    assert [str(e) for e in errors] == ["step: a broken policy"]


def _command(keys: Keys, robot: int, tick: int) -> _Sample:
    header = m.Header(robot, tick, 0.0, tick + 1)
    return _Sample(keys.robot("cmd", robot), m.encode(m.Cmd(header, np.zeros(2))))


def _round(inbox, keys, tick, speakers, timeout_s):
    """The commands of `speakers` for `tick` come in; then robots 0-2 are waited for."""
    on_sample = inbox.callback(keys, "cmd")
    for robot in speakers:
        on_sample(_command(keys, robot, tick))
    started = time.monotonic()
    got = inbox.wait_all(tick, {0, 1, 2}, timeout_s)
    return set(got), time.monotonic() - started


def test_a_sender_silent_for_a_whole_round_is_not_waited_for_until_it_speaks_again():
    """Lockstep's sim server, radio and direct-mode agents wait for the robots not seen dead.
    A frozen or pose-less robot costs one deadline, not one per round; one never heard yet
    (a run's start) and one whose late command came in are waited for."""
    keys = Keys("t")
    inbox = inbox_mod.TickInbox()
    assert _round(inbox, keys, 0, [0, 1], 0.3)[1] >= 0.3  # robot 2 never heard: waited for
    assert _round(inbox, keys, 1, [0, 1, 2], 5.0)[0] == {0, 1, 2}
    got, waited = _round(inbox, keys, 2, [0, 1], 0.3)  # robot 2 falls silent
    assert got == {0, 1} and waited >= 0.3
    got, waited = _round(inbox, keys, 3, [0, 1], 5.0)  # silent all of round 2: not waited for
    assert got == {0, 1} and waited < 2.0
    inbox.callback(keys, "cmd")(_command(keys, 2, 3))  # its command of round 3 comes, late
    got, waited = _round(inbox, keys, 4, [0, 1], 0.3)  # heard again: waited for
    assert got == {0, 1} and waited >= 0.3
    assert _round(inbox, keys, 5, [0, 1, 2], 5.0)[0] == {0, 1, 2}


def test_realtime_waits_only_for_the_senders_heard_lately():
    """The realtime radio waits for the live agents' tx of each pose; one silent for longer
    than silent_s (frozen) is not waited for, one never heard (a run's start) is."""
    keys = Keys("t")
    latest = inbox_mod.LatestBySender(keys, "tx")
    for robot in (0, 1, 2):
        latest.on_sample(_Sample(keys.robot("tx", robot), b"x"))
    time.sleep(0.3)
    since = time.monotonic()
    for robot in (0, 1):
        latest.on_sample(_Sample(keys.robot("tx", robot), b"x"))
    assert latest.not_silent({0, 1, 2, 3}, 0.2) == {0, 1, 3}  # 2 silent, 3 never heard
    assert latest.wait_count_since(since, 2, 5.0) is True  # at once: 0 and 1 have sent
    assert latest.wait_count_since(since, 3, 0.1) is False  # the time ran out


def test_a_realtime_delay_hands_on_each_senders_newest_tx_old_enough():
    keys = Keys("t")
    latest = inbox_mod.LatestBySender(keys, "tx", history=8)
    latest.on_sample(_Sample(keys.robot("tx", 0), b"first"))
    time.sleep(0.3)
    latest.on_sample(_Sample(keys.robot("tx", 0), b"second"))
    latest.on_sample(_Sample(keys.robot("tx", 1), b"new"))
    assert latest.fresh(5.0) == {0: b"second", 1: b"new"}  # no delay: the newest
    assert latest.fresh(5.0, hold_s=0.2) == {0: b"first"}  # 1's only tx is too new yet
    assert latest.fresh(0.1, hold_s=0.2) == {}  # and 0's first is too old to count


def test_a_delayed_bundle_waits_for_the_freshest_tx_that_ripen_in_its_window():
    keys = Keys("t")
    latest = inbox_mod.LatestBySender(keys, "tx", history=8)
    first = time.monotonic()
    latest.on_sample(_Sample(keys.robot("tx", 0), b"a"))
    time.sleep(0.2)
    second = time.monotonic()
    latest.on_sample(_Sample(keys.robot("tx", 0), b"b"))
    # b ripens 0.3 s after it came, within a window to 2 s from now: wait for it
    assert latest.last_ripe(0.3, time.monotonic() + 2.0) == pytest.approx(second + 0.3, abs=0.05)
    # a window that closes before b ripens: a's ripening is the last worth waiting for
    assert latest.last_ripe(0.3, first + 0.45) == pytest.approx(first + 0.3, abs=0.05)
    # nothing ripens in the window any more: now
    assert latest.last_ripe(0.0, first) == pytest.approx(time.monotonic(), abs=0.05)


@pytest.mark.parametrize("dim", [2, 3])
def test_the_warm_up_leaves_the_agent_as_it_found_it(dim):
    """An agent warmed up on made-up messages (as the fork server and a standalone agent do
    before their first pose) then steps exactly as one that was not."""
    pol = policy_mod.load(policy_mod.shipped_path(dim), dim=dim)
    warmed, cold = (AgentCore(0, 1, 3, pol, 5.0, 10.0, 12.0) for _ in range(2))
    assert loop.warm_up(warmed) > 0.0
    rng = np.random.default_rng(5)
    for _ in range(10):
        for a, b in zip(warmed.outgoing(), cold.outgoing(), strict=True):  # its broadcast
            np.testing.assert_array_equal(a, b)
        pos, vel = rng.normal(size=dim), rng.normal(size=dim)
        peer = cold.outgoing()  # the peer echoes robot 0's blocks, the same on both sides
        peers = [Peer(1, 2, pos + rng.normal(size=dim), np.zeros(dim), *peer)]
        np.testing.assert_array_equal(warmed.step(pos, vel, peers), cold.step(pos, vel, peers))
