"""The onboard loop of one agent over Zenoh, in lockstep (DESIGN.md "Processes", agent 1-4).

Per tick t: its pose from `mocap/<id>` → `tx/<id>` (its state and blocks of t − 1) → the bundle
`rx/<id>` of its in-range peers' tx → AgentCore → `cmd/<id>`. Zenoh callbacks only store the
latest payload per key (no work on Zenoh's threads); the loop waits with deadlines. A pose older
than `watchdog_ticks` control periods makes it command braking and report it on `status/<id>`.
"""

from __future__ import annotations

import collections
import threading
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import msgpack
import numpy as np
import zenoh

from agent import messages as msg
from agent.errors import ConfigError
from agent.estimation import VelocityEstimator
from agent.keys import Keys
from agent.lane import LockstepLane
from agent.transport import round_qos

if TYPE_CHECKING:
    from agent.core import AgentCore


@dataclass(frozen=True)
class LoopSettings:
    dt_s: float = 0.05
    a_max: float = 1.0
    wait_s: float = 5.0  # lockstep: how long to wait for this tick's pose or bundle
    first_wait_s: float = 60.0  # for tick 0, while the other processes start
    watchdog_ticks: int = 3  # a pose older than this many periods makes the robot brake
    # Override for lockstep, where sim time stands still between rounds: a pose is only stale
    # when the round's deadline has passed (the sim server brakes the robot then anyway).
    watchdog_override_s: float | None = None
    gone_s: float = 80.0  # with no pose for this long the loop ends
    linger_s: float = 0.5  # at shutdown, between the last command and withdrawing the token
    max_peer_age_ticks: int = 3  # peer messages older than this are dropped, not aggregated
    estimator: str = "measured"  # velocity from mocap ("measured") or from positions ("kalman")
    status_every: int = 100  # ticks between status/<id> reports
    rate_hz: float = 20.0  # realtime: the loop's rate on the wall clock
    # Realtime: the tx broadcast goes out this fraction of a period after the pose's stamp,
    # not at once. The command path (pose -> command) then has the CPU and the network to itself;
    # the peers use the broadcast at their next step, a period later, either way. Below 0.5:
    # the radio gathers the tx of a pose for 0.7 of a period (sim.radio.REALTIME_WINDOW), and
    # the robots that step last broadcast later than the phase.
    tx_phase: float = 0.25
    # Realtime: the timing samples (latency, ages, periods) start this long after the first
    # pose. The first poses meet cold routes and caches: at 20 agents the first three took
    # 20-45 ms from mocap to command against 5 in the steady state, and alone they made the p99
    # of a 300-tick run.
    warmup_s: float = 1.0

    def __post_init__(self) -> None:
        if not self.warmup_s >= 0.0:
            raise ConfigError(f"loop: warmup_s {self.warmup_s!r} must be ≥ 0")
        if not 0.0 <= self.tx_phase < 0.5:
            raise ConfigError(
                f"loop: tx_phase {self.tx_phase!r} must lie in [0, 0.5) of a period"
                " (the broadcast must reach the radio's window and the peers' next step)"
            )


# A window that takes the tx of every tick: realtime judges each message by its age instead.
ANY_TICK = 2**62


def warm_up(core: AgentCore) -> float:
    """One made-up tick through an agent's code paths, with no I/O: a pose decoded, a tx
    encoded, a bundle of it decoded, the step taken (with one peer and with none), a command
    encoded; then the core is reset. Returns the seconds it took.

    The first call of each costs milliseconds where the steady state costs microseconds (the
    compiled step: 4 ms against 0.1 in a forked agent). A fork server that warms up once before
    it forks gives its children warm code (their first step 0.5 ms); on a robot the agent warms
    up before it announces itself. Without it, in realtime at 12-20 robots on 2 cores, 4-32 of
    the first commands came after the next tick (a first step of 25-65 ms each, 12 alone); with
    it none did (docs/runtime_performance.md, session 13)."""
    started = time.monotonic()
    dim, zero = core.dim, np.zeros(core.dim)
    mocap = msg.Mocap(msg.Header(msg.COORDINATOR, 0, 0.0, 1), zero, np.full(dim, 0.1))
    pose, _ = msg.decode(msg.encode(mocap), "mocap", sender=msg.COORDINATOR, dim=dim)
    blocks, group_blocks = core.outgoing()
    near = np.full(dim, 0.5 * core.d_same_m)  # a peer in range
    peer = msg.Tx(
        msg.Header(core.robot_id + 1, 0, 0.0, 1), core.group, near, zero, blocks, group_blocks
    )
    bundle = msg.Rx(msg.Header(msg.RADIO, 0, 0.0, 1), (msg.encode(peer),))
    _, peers, drops = msg.decode_rx_batch(msg.encode(bundle), 0, *core.tx_shape)
    if pose is None or peers is None or len(peers) != 1:  # the messages changed, not this
        raise RuntimeError(f"warm-up: its made-up messages no longer decode ({drops})")
    u = core.step(pose.pos, pose.vel, peers)
    core.step(pose.pos, pose.vel, core.no_peers())
    mine = msg.Tx(msg.Header(core.robot_id, 0, 0.0, 1), core.group, zero, zero, *core.outgoing())
    msg.encode(mine)
    msg.encode(msg.Cmd(msg.Header(core.robot_id, 0, 0.0, 2), u))
    if core.compiled:  # the lane's two calls too: their first cost realtime 3 ticks' commands
        guard = msg.SeqGuard()
        guard.accept(peer.header.sender, 0)  # the table holds the peer
        lane = LockstepLane(core, guard)
        took = lane.pose(msg.encode(mocap), 0, 0.0, 1)
        if not took or not lane.bundle(msg.encode(bundle), 0, 0, lane.pos, lane.vel, 0.0, 2):
            raise RuntimeError("warm-up: the lane no longer takes its made-up messages")
    core.reset()
    return time.monotonic() - started


class _Latest:
    """Latest payload per tick, filled by a Zenoh callback, read by the callbacks that drive
    the loop (or, direct lockstep, waited for by the loop: wait_for)."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.payloads: dict[int, bytes] = {}
        self.newest = -1
        self.arrived = 0.0  # when the newest payload came (Zenoh's thread, monotonic clock)
        self.taken_arrived = 0.0  # the same, of the payload latest() returned last

    def put(self, tick: int, payload: bytes) -> None:
        with self.cond:
            if tick >= self.newest:
                self.arrived = time.monotonic()
            self.payloads[tick] = payload
            self.newest = max(self.newest, tick)
            for old in [t for t in self.payloads if t < self.newest - 4]:
                del self.payloads[old]
            self.cond.notify_all()

    def take(self, tick: int) -> bytes | None:
        """The payload of `tick`, removed, or None if it is not here (yet)."""
        with self.cond:
            return self.payloads.pop(tick, None)

    def latest(self) -> tuple[int, bytes | None]:
        """The newest tick and its payload (realtime: the freshest data, whatever its tick)."""
        with self.cond:
            self.taken_arrived = self.arrived
            return self.newest, self.payloads.get(self.newest)

    def wait_for(
        self, tick: int, timeout_s: float, abandon=None, poll_s: float = 0.25
    ) -> bytes | None:
        """The payload of `tick`, or None at the deadline, once a newer tick is here, or (polled
        every poll_s) once abandon() is true: the round is over (waiting longer only makes the
        next one late too), or the agent is stopping."""
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while tick not in self.payloads:
                left = deadline - time.monotonic()
                if left <= 0 or self.newest > tick or (abandon is not None and abandon()):
                    return self.payloads.get(tick)
                self.cond.wait(left if abandon is None else min(left, poll_s))
            return self.payloads.pop(tick)


@dataclass
class _Round:
    """Where an event-driven lockstep agent is (LockstepAgent.run)."""

    tick: int = 0
    phase: str = "idle"  # "pose", "bundle", "done"
    max_ticks: int | None = None
    pose: tuple = ()  # (pos, vel) of the round, once its pose is in
    bundle_due: float = 0.0  # monotonic: the end of the wait for the bundle
    last_pose_at: float = 0.0
    braking: bool = False
    failed: Exception | None = None  # what ended the loop on a callback's thread


def _peek_tick(payload: bytes) -> int | None:
    """The tick of a payload without decoding it all (the loop validates it): the header keys
    come first, so a bundle of 90 peers is not unpacked on Zenoh's thread (3 µs instead of 14)."""
    offset = msg.TICK_OFFSETS.get(payload[:4])
    if offset is not None:  # a binary record: tx, mocap, rx or cmd
        if len(payload) < offset + 8:
            return None
        tick = int.from_bytes(payload[offset : offset + 8], "little")
        return tick if tick < 2**62 else None
    try:
        unpacker = msgpack.Unpacker(raw=False, max_buffer_size=len(payload) + 16)
        unpacker.feed(payload)
        for _ in range(min(unpacker.read_map_header(), 8)):
            if unpacker.unpack() == "t":
                tick = unpacker.unpack()
                ok = isinstance(tick, int) and not isinstance(tick, bool) and tick >= 0
                return tick if ok else None
            unpacker.skip()
    except Exception:  # any garbage: dropped, counted by the loop's decode
        return None
    return None


class LockstepAgent:
    """The lockstep loop. With a radio it is driven by its messages: the pose's callback sends
    the tx and the bundle's sends the command (`_advance`, on the Zenoh callback's thread), and
    the thread that calls `run` only keeps the deadlines (the round's, the watchdog's) and the
    stop. A message then wakes one thread of this process instead of two (lockstep 4-21% more
    ticks per second, measured side by side: README, Benchmarks). A message's common case takes
    the lane (agent.lane: `_lane_pose`, `_lane_bundle`), one compiled call from the callback to
    the next message sent; any other message, and a swarm key or the Kalman filter, takes the
    general path (`_advance`), which says and counts what it drops. With `direct_roster` (the ids
    of the swarm) there is no radio: the agent subscribes to every `tx/*` itself, waits in `run`
    for the live robots' tx of the tick and keeps the peers within R by its own view (AgentCore
    does that)."""

    event_driven = True  # with a radio; False (direct mode): the loop waits for each message
    uses_lane = True  # the compiled path of a round's common case (agent.lane), where it fits
    lane_callbacks = True  # the lane takes a round's messages straight in their callbacks

    def __init__(
        self,
        core: AgentCore,
        session: zenoh.Session,
        keys: Keys,
        settings: LoopSettings,
        direct_roster: set[int] | None = None,
        signer: msg.Signer | None = None,
        announce: bool = True,
        silent=None,
        halt=None,
    ):
        self.core, self.session, self.keys, self.settings = core, session, keys, settings
        self.signer = signer  # with a swarm key: only authenticated messages are used
        self.roster = None if direct_roster is None else set(direct_roster) - {core.robot_id}
        self.id = core.robot_id
        self.counters = {"dropped": 0, "watchdog": 0, "ticks": 0}
        self.seq = msg.first_seq()
        self.guard = msg.SeqGuard()  # mocap, bundles and peers: replayed or reordered -> dropped
        self.stop = threading.Event()
        self.mocap, self.rx = _Latest(), _Latest()
        self.last_pose_tick = -1
        self.vel_est = np.zeros(core.dim)
        self.last_accel = np.zeros(core.dim)  # the last command sent
        # The round, for the callbacks that drive it (event_driven): its tick, what it waits
        # for ("pose", "bundle"; "done" once the loop has ended), the pose it took, when its
        # wait for the bundle ends. `lock` keeps it; `wake` tells `run` that it changed.
        self.event_driven = self.event_driven and direct_roster is None
        self.lock, self.wake = threading.Lock(), threading.Event()
        self.round = _Round()
        self.kalman = (
            VelocityEstimator(core.dim, settings.dt_s) if settings.estimator == "kalman" else None
        )
        # The compiled path of a round's common case (agent.lane): poses with measured
        # velocity, bundles that pass whole, no swarm key. Anything else takes the general one.
        lane_fits = self.uses_lane and signer is None and self.kalman is None and core.compiled
        self.lane = LockstepLane(core, self.guard) if lane_fits else None

        def store(box: _Latest, fast=None):
            """The callback that files a message in its box and lets the round go on; with
            `fast` (the lane's _lane_pose or _lane_bundle), that takes it first if it can."""

            lock = self.lock

            def on_sample(sample: zenoh.Sample) -> None:
                payload = sample.payload.to_bytes()
                if fast is not None:  # the lane first, the lock held (inline: a call less)
                    with lock:
                        try:
                            if fast(payload):
                                return
                        except Exception as exc:  # it ends the loop, as in _advance_guarded
                            self._fail(exc)
                            return
                payload = msg.open_sealed(payload, self.signer)
                if payload is None:
                    self.counters["forged"] = self.counters.get("forged", 0) + 1
                    return
                tick = _peek_tick(payload)
                if tick is None:
                    self.counters["dropped"] += 1
                    return
                box.put(tick, payload)
                if self.event_driven:
                    self._advance_guarded()

            return on_sample

        qos = round_qos()

        # indirect=True (zenoh-python's default, named because the loop relies on it): each
        # callback runs on a Python thread of its own, fed by Zenoh's network thread, so the
        # callbacks that drive a lockstep round (compute and publish, no waits) never hold up
        # Zenoh's own threads.
        def subscribe(topic: str, box: _Latest, fast=None):
            handler = zenoh.handlers.Callback(store(box, fast), indirect=True)
            return session.declare_subscriber(keys.robot(topic, self.id), handler)

        lane_driven = self.lane is not None and self.event_driven and self.lane_callbacks
        self.subs = [subscribe("mocap", self.mocap, self._lane_pose if lane_driven else None)]
        if self.roster is None:
            self.subs.append(subscribe("rx", self.rx, self._lane_bundle if lane_driven else None))
        else:
            self.heard, on_tx = self._tx_inbox(keys, signer)
            self.subs.append(session.declare_subscriber(keys.all_robots("tx"), on_tx))
            self.live = LiveRobots(session, keys)
        self.pub_tx = session.declare_publisher(keys.robot("tx", self.id), **qos)
        self.pub_cmd = session.declare_publisher(keys.robot("cmd", self.id), **qos)
        self.pub_status = session.declare_publisher(keys.robot("status", self.id))
        # Liveliness: at once, or (a restarted agent) when it has joined the run, so that the
        # sim server does not wait for it before it can answer.
        self.token = self._announce() if announce else None
        self.silent = silent or (lambda tick: False)  # a freeze fault: alive but silent
        # A kill or restart fault: the loop ends at that tick (halted_at), saying nothing more;
        # the process then exits the way the fault asks.
        self.halt = halt or (lambda tick: False)
        self.halted_at: int | None = None
        self.faultless = halt is None and silent is None  # no fault plan asks the gate

    @staticmethod
    def _tx_inbox(keys: Keys, signer):
        """Direct mode: where the tx heard on `tx/*` go (lockstep: by tick), and the callback
        that files them."""
        inbox = TickInbox()
        return inbox, inbox.callback(keys, "tx", signer)

    def _header(self, tick: int) -> msg.Header:
        self.seq += 1
        return msg.Header(self.id, tick, time.monotonic(), self.seq)

    def _send_cmd(self, tick: int, accel: np.ndarray) -> None:
        h = self._header(tick)
        cmd = msg.encode_cmd(h.sender, h.tick, h.stamp_s, h.seq, accel)
        self.pub_cmd.put(msg.seal(cmd, self.signer))
        self.last_accel = accel

    def brake(self, tick: int) -> None:
        """Command the deceleration that stops the robot, and say so on `status/<id>`."""
        self._send_cmd(tick, self._braking())
        self._status(tick, "braking")

    def _braking(self) -> np.ndarray:
        """The deceleration that stops the robot from its estimated velocity within a period
        (or as far as a_max allows), the estimate then taken to be what that leaves. Braking
        blind, with no pose, the robot so comes to a standstill: braked again and again from
        the last velocity measured, it was pushed on past it, faster and faster (realtime, a
        60-tick mocap dropout: from 1.5 m/s down to 0.5, then up to 2.7 m/s)."""
        s = self.settings
        accel = np.clip(-self.vel_est / s.dt_s, -s.a_max, s.a_max)
        self.vel_est = self.vel_est + accel * s.dt_s
        return accel

    def _status(self, tick: int, state: str) -> None:
        status = msg.Status(self._header(tick), state, dict(self.counters))
        self.pub_status.put(msg.seal(msg.encode(status), self.signer))

    def _announce(self):
        return self.session.liveliness().declare_token(self.keys.robot("alive", self.id))

    def run(self, max_ticks: int | None = None, start_tick: int = 0) -> None:
        """Lockstep from start_tick (a restarted agent: the tick it rejoins at) to max_ticks."""
        if not self.event_driven:
            return self._run_direct(max_ticks, start_tick)
        try:
            self._supervise(max_ticks, start_tick)
        finally:  # the callbacks say nothing more once the loop has ended, however it ended
            with self.lock:
                self.round.phase = "done"
        if self.round.failed is not None:
            raise self.round.failed

    def _supervise(self, max_ticks: int | None, start_tick: int) -> None:
        """The event-driven loop's deadlines, while the callbacks take the rounds."""
        r, s = self.round, self.settings
        watchdog_s = self._watchdog_s()
        # The callbacks do not wake this thread when a round moves on (that was the wake per
        # message saved), so it wakes at least this often to see a new round's deadlines: a
        # deadline is then kept to within this much. And a stop (SIGTERM) is seen within it.
        slice_s = min(0.25, s.wait_s)
        with self.lock:
            r.tick, r.phase, r.max_ticks = start_tick, "pose", max_ticks
            r.last_pose_at = time.monotonic()
        self._advance_guarded()
        while True:
            # Sleep to the next deadline (the bundle's, the watchdog's, the loop's end).
            with self.lock:
                if r.phase == "done" or self.stop.is_set():
                    break
                now = time.monotonic()
                due = [now + slice_s]
                if r.phase == "bundle":
                    due.append(r.bundle_due)
                elif self.last_pose_tick >= 0:
                    due.append(r.last_pose_at + (s.gone_s if r.braking else watchdog_s))
            self.wake.wait(max(0.0, min(due) - now))
            self.wake.clear()
            with self.lock:
                if r.phase == "done":
                    break
                self._advance()  # the bundle's deadline may have passed
                stale = time.monotonic() - r.last_pose_at
                if r.phase == "pose" and self.last_pose_tick >= 0:
                    if stale >= watchdog_s and not r.braking:
                        self.counters["watchdog"] += 1
                        self.brake(r.tick)
                        r.braking = True
                    if stale > s.gone_s:  # no pose for so long that the run is gone: leave
                        r.phase = "done"

    def _watchdog_s(self) -> float:
        """How old the pose may grow before the robot brakes."""
        s = self.settings
        return s.watchdog_override_s or s.watchdog_ticks * s.dt_s

    def _advance_guarded(self) -> None:
        """_advance on a Zenoh callback's thread: an error ends the loop, and `run` raises it."""
        with self.lock:
            try:
                self._advance()
            except Exception as exc:
                self._fail(exc)

    def _fail(self, exc: Exception) -> None:
        self.round.phase, self.round.failed = "done", exc
        self.wake.set()

    # The lane's two callbacks below do inline what _lane_tx, _await_bundle and _lane_cmd do
    # for the general path: an agent of a swarm runs them with its caches cold, where each
    # Python call more costs it 1-3 µs. Inlined (with the gate's fault checks skipped when no
    # fault plan asks), they took 10-18 µs off its 150-180 a tick (90 peers, three runs of two
    # agents in turns, each callback after 64 MiB written over, as benchmarks.agent_tick does).

    def _lane_pose(self, payload: bytes) -> bool:
        """A pose's common case, all of it in one go (the lock held): the pose of the round,
        taken by the lane, and its tx sent. False: nothing done, the general path files it."""
        r = self.round
        tick = r.tick
        if r.phase != "pose" or self.stop.is_set() or not self._gate_open(tick):
            return False
        if r.max_ticks is not None and tick >= r.max_ticks:
            return False
        lane, now = self.lane, time.monotonic()
        if not lane.pose(payload, tick, now, self.seq + 1):
            return False
        self.seq += 1
        self.pub_tx.put(lane.tx)  # as _lane_tx
        self.last_pose_tick, self.vel_est = tick, lane.vel
        r.last_pose_at, r.braking = now, False  # as _await_bundle
        r.pose, r.phase = (lane.pos, lane.vel), "bundle"
        r.bundle_due = now + self.settings.wait_s
        if self.rx.newest >= tick:  # its bundle came first, and waits in its box
            self._advance()
        return True

    def _lane_bundle(self, payload: bytes) -> bool:
        """A bundle's common case in one go (the lock held): the bundle of the round, taken by
        the lane, and the command sent. False: nothing done, the general path files it."""
        r = self.round
        tick = r.tick
        if r.phase != "bundle" or self.stop.is_set():
            return False
        lane, oldest = self.lane, tick - self.settings.max_peer_age_ticks
        if not lane.bundle(payload, tick, oldest, *r.pose, time.monotonic(), self.seq + 1):
            return False
        self.seq += 1
        self.pub_cmd.put(lane.cmd)  # as _lane_cmd
        self.last_accel = lane.accel
        self._round_done(tick)
        r.tick, r.phase = tick + 1, "pose"
        if (r.max_ticks is not None and r.tick >= r.max_ticks) or self.mocap.newest > tick:
            self._advance()  # the loop's end, or the next pose already here
        return True

    def _await_bundle(self, pose: tuple) -> None:
        """The round has its pose (pos, vel): now it waits for its bundle."""
        r = self.round
        r.last_pose_at = time.monotonic()
        r.braking = False
        r.pose, r.phase = pose, "bundle"
        r.bundle_due = r.last_pose_at + self.settings.wait_s

    def _advance(self) -> None:
        """Take the round as far as the messages that are here let it go (the lock held)."""
        r = self.round
        while r.phase in ("pose", "bundle"):  # not before the loop has begun, nor after
            if self.stop.is_set() or (r.max_ticks is not None and r.tick >= r.max_ticks):
                r.phase = "done"
                self.wake.set()
                return
            tick = r.tick
            if r.phase == "pose":
                payload = self.mocap.take(tick)
                if payload is None:
                    if self.mocap.newest <= tick:
                        return
                    r.tick = self.mocap.newest  # we fell behind: join the newest tick
                    continue
                taken = self._take_pose(tick, payload)
                if taken is None:
                    return  # a bad or replayed pose: wait for this tick's pose still
                if taken == "halt":
                    r.phase = "done"
                    self.wake.set()
                    return
                if taken == "silent":
                    r.last_pose_at = time.monotonic()
                    r.tick += 1
                    continue
                self._await_bundle(taken)
            else:
                bundle = self.rx.take(tick)
                if bundle is None:
                    if self.mocap.newest > tick:
                        # The next pose is here: the sim server has moved on, and a late
                        # command would only make the next round late as well.
                        self._count("late_rounds")
                        r.tick, r.phase = self.mocap.newest, "pose"
                        continue
                    if time.monotonic() < r.bundle_due:
                        return
                self._finish_round(tick, *r.pose, bundle)
                r.tick, r.phase = tick + 1, "pose"

    def _take_pose(self, tick: int, payload: bytes):
        """The pose of the round: decoded, checked, through the fault gate and the estimator,
        and this robot's tx sent. Returns (pos, vel), "halt", "silent", or None (dropped)."""
        if self.lane is not None and self._gate_open(tick):
            pose = self._lane_tx(tick, payload)
            if pose is not None:
                return pose
        pose, _ = msg.decode(payload, "mocap", sender=msg.COORDINATOR, dim=self.core.dim)
        if pose is None or pose.header.tick != tick:
            self.counters["dropped"] += 1
            return None
        if not self.guard.accept(msg.COORDINATOR, pose.header.seq):
            self._count("replayed")
            return None
        gate = self._gate(tick)
        if gate is not None:
            return gate
        pos, vel = self._estimate(pose)
        self.last_pose_tick = tick
        blocks, group_blocks = self.core.outgoing()
        tx = msg.Tx(self._header(tick), self.core.group, pos, vel, blocks, group_blocks)
        self.pub_tx.put(msg.seal(msg.encode(tx), self.signer))
        return pos, vel

    def _estimate(self, pose: msg.Mocap) -> tuple[np.ndarray, np.ndarray]:
        """Position and velocity from a pose: as measured, or from the Kalman filter (velocity
        and a smoothed position from positions; the ticks without a pose since the last one are
        predicts alone); a pose without velocity keeps the last one."""
        pos, vel = pose.pos, pose.vel
        if self.kalman is not None:
            if self.last_pose_tick >= 0:  # the frames missed since the last pose: coast them
                self.kalman.coast(pose.header.tick - self.last_pose_tick - 1)
            pos, vel = self.kalman.step(pose.pos)
        elif vel is None:
            vel = self.vel_est
        self.vel_est = vel
        return pos, vel

    def _lane_tx(self, tick: int, payload: bytes) -> tuple | None:
        """The lane's take of the pose of `tick`, and this robot's tx sent: (pos, vel), or None
        (not a pose the lane takes; nothing done)."""
        lane = self.lane
        if not lane.pose(payload, tick, time.monotonic(), self.seq + 1):
            return None
        self.seq += 1
        self.pub_tx.put(lane.tx)
        self.last_pose_tick, self.vel_est = tick, lane.vel
        return lane.pos, lane.vel

    def _lane_cmd(self, tick: int, payload: bytes | None, pos, vel) -> bool:
        """The lane's take of the bundle of `tick`: the step from the pose (pos, vel) and the
        command sent. False: not a bundle the lane takes (or no lane); nothing done."""
        lane = self.lane
        if lane is None or payload is None:
            return False
        oldest = tick - self.settings.max_peer_age_ticks
        if not lane.bundle(payload, tick, oldest, pos, vel, time.monotonic(), self.seq + 1):
            return False
        self.seq += 1
        self.pub_cmd.put(lane.cmd)
        self.last_accel = lane.accel
        return True

    def _finish_round(self, tick: int, pos, vel, peers: bytes | msg.TxBatch | None) -> None:
        """The step from the round's peers (its bundle, None for none, or the peers decoded),
        and its command (a round with a pose is never one of braking: the pose ended that)."""
        if isinstance(peers, msg.TxBatch):
            self._send_cmd(tick, self.core.step(pos, vel, peers))
        elif not self._lane_cmd(tick, peers, pos, vel):
            self._send_cmd(tick, self.core.step(pos, vel, self._peers(peers, tick)))
        self._round_done(tick)

    def _round_done(self, tick: int) -> None:
        """The round of `tick` has sent its command: count it (and say so now and then)."""
        self.counters["ticks"] += 1
        if tick % self.settings.status_every == 0:
            self._status(tick, "running")

    def _run_direct(self, max_ticks: int | None, start_tick: int) -> None:
        """Direct mode: the loop waits for its pose, then for the tx of the live robots."""
        tick = start_tick
        s = self.settings
        watchdog_s = self._watchdog_s()
        last_pose_at = time.monotonic()
        braking = False
        while not self.stop.is_set() and (max_ticks is None or tick < max_ticks):
            # Wait in slices of the watchdog period, so a stale pose brakes within it.
            wait = watchdog_s if tick > start_tick else s.first_wait_s
            # A stop (SIGTERM) ends even the long first wait within a quarter of a second.
            payload = self.mocap.wait_for(tick, wait, abandon=self.stop.is_set)
            if self.stop.is_set():
                break
            if payload is None:
                if self.mocap.newest > tick:  # we fell behind: join the newest tick
                    tick = self.mocap.newest
                    continue
                if (
                    self.last_pose_tick >= 0
                    and time.monotonic() - last_pose_at >= watchdog_s
                    and not braking
                ):
                    self.counters["watchdog"] += 1
                    self.brake(tick)
                    braking = True
                if self.last_pose_tick >= 0 and time.monotonic() - last_pose_at > s.gone_s:
                    return  # no pose for so long that the run is gone: leave (bounded)
                continue
            taken = self._take_pose(tick, payload)
            if taken is None:
                continue
            if taken == "halt":
                return
            last_pose_at = time.monotonic()
            if taken == "silent":  # its watchdog does not speak either
                tick += 1
                continue
            braking = False
            heard = self.heard.wait_all(tick, self._live_peers, s.wait_s, self.stop)
            heard.pop(self.id, None)
            peers = self._decode_peers(list(heard.values()), tick, list(heard))
            self._finish_round(tick, *taken, peers)
            tick += 1

    def _gate(self, tick: int) -> str | None:
        """What the fault plan makes of this tick, once its pose is in: "halt" (a kill or
        restart takes the agent down here: halted_at), "silent" (frozen: it hears its pose and
        says nothing), or None. A restarted agent announces itself with its first pose."""
        if self.halt(tick):
            self.halted_at = tick
            return "halt"
        if self.token is None:
            self.token = self._announce()
        if self.silent(tick):
            self._count("silent_ticks")
            return "silent"
        return None

    def _gate_open(self, tick: int) -> bool:
        """Whether _gate would let this tick's pose through as it is (no side effects)."""
        if self.token is None:
            return False
        return self.faultless or (not self.halt(tick) and not self.silent(tick))

    def _live_peers(self) -> set[int]:
        return self.live.expected(self.roster)

    def _peers(self, payload: bytes | None, tick: int | None) -> msg.TxBatch:
        """The peers of a bundle: the bundle of `tick` with the tx of its last
        max_peer_age_ticks (lockstep), or (tick None: realtime, where each message is judged by
        its age when it is used) any bundle with the tx of any tick."""
        if payload is None:
            return self.core.no_peers()
        if tick is None:
            header, peers = self._bundle(payload, ANY_TICK, 0)
        else:
            header, peers = self._bundle(payload, tick, tick - self.settings.max_peer_age_ticks)
        if header is None or (tick is not None and header.tick != tick):
            self.counters["dropped"] += 1
            return self.core.no_peers()
        if not self.guard.accept(msg.RADIO, header.seq):
            self._count("replayed")
            return self.core.no_peers()
        return self._fresh(peers)

    def _bundle(self, payload: bytes, tick: int, oldest: int):
        """The header and the peers' tx records of a bundle (header None: a bad bundle)."""
        header, peers, drops = msg.decode_rx_batch(
            payload,
            tick,
            *self.core.tx_shape,
            oldest_tick=oldest,
            signer=self.signer,  # each record still carries its sender's tag
        )
        if header is not None:  # a bad bundle is counted once, by the caller
            self.counters["dropped"] += len(drops)
        return header, peers

    def _fresh(self, peers: msg.TxBatch) -> msg.TxBatch:
        """The peers whose tx is not older than one already used (realtime: the radio's latest
        may come again, never an older one)."""
        refused = self.guard.rejected
        fresh = self.guard.accept_many(peers.ids, peers.seqs, allow_equal=True)
        refused = self.guard.rejected - refused
        if refused:
            self._count("replayed", refused)
            peers = peers.take(fresh)
        return peers

    def _decode_peers(self, payloads, tick: int, key_senders, oldest: int | None = None):
        """Direct mode: the tx heard straight off `tx/<id>` (their tags checked already), of
        ticks oldest..tick (by default the last max_peer_age_ticks)."""
        peers, drops = msg.decode_tx_batch(
            payloads,
            tick,
            *self.core.tx_shape,
            oldest_tick=tick - self.settings.max_peer_age_ticks if oldest is None else oldest,
            key_senders=key_senders,
        )
        self.counters["dropped"] += len(drops)
        return self._fresh(peers)

    def _count(self, name: str, n: int = 1) -> None:
        self.counters[name] = self.counters.get(name, 0) + n

    def close(self) -> None:
        """Clean shutdown: a stop command first (the braking of the watchdog: a command of
        zero acceleration would leave the robot coasting), then close what was declared."""
        # For the next tick: the command of the last one must stand as it was sent.
        self._send_cmd(self.last_pose_tick + 1, self._braking())
        # Liveliness is not ordered with data: a token withdrawn at once can overtake the last
        # command, and the sim server would stop waiting for it. Give the data a head start.
        time.sleep(self.settings.linger_s)
        if self.token is not None:
            self.token.undeclare()
        for sub in self.subs:
            sub.undeclare()
        if self.roster is not None:
            self.live.close()


@dataclass
class _Pace:
    """Where an event-driven realtime agent is (RealtimeAgent): the pose callback steps, the
    thread that calls `run` keeps the broadcast's time, the watchdog and the stop."""

    phase: str = "idle"  # "running", "done"
    max_ticks: int | None = None
    start_tick: int = 0
    pose_tick: int = -1  # the newest pose looked at
    k: int = 0  # poses stepped on
    braking: bool = False
    last_step: float = 0.0
    last_pose_at: float = 0.0  # when the last pose (stepped on, or heard while silent) came
    brake_at: float = float("inf")
    sample_from: float = float("inf")  # set by the first pose
    tx_guess: float = float("inf")  # when the next pose's broadcast will be about due
    sleep_until: float = 0.0  # when the thread of `run` wakes next, if nothing wakes it
    failed: Exception | None = None  # what ended the loop on a callback's thread


# The broadcast goes out up to this much before its time: the thread that sends it wakes once
# a period at about that time, and it is not woken again for a difference this small.
TX_SLACK_S = 0.001
STANDSTILL_M_S = 1e-6  # realtime braking blind: an estimated speed below this is a standstill


class RealtimeAgent(LockstepAgent):
    """The same agent on the wall clock. The sim server (or a real mocap system) publishes
    poses at rate_hz; the agent steps as soon as a new pose arrives, with the freshest peer
    messages it holds, dropping those older than max_peer_age_ticks periods. With no new pose
    for watchdog_ticks periods it brakes.

    It is driven by its messages, as the lockstep agent is: the pose's Zenoh callback steps and
    sends the command, the bundle's decodes the bundle (between two poses, so that a pose costs
    only its own decode, the step and the command). The thread that calls `run` sends the tx
    broadcast tx_phase of a period after the pose (the peers use it at their next step anyway,
    and sent at once it would compete with the other robots' command paths for the CPU and the
    network), brakes on a stale pose and sees the stop. It wakes about once a period, at the
    broadcast's time; a pose wakes it only when its broadcast falls before that, and a pose
    met past its broadcast's time (the robot stepped late) sends it at once itself.

    It measures how late after the pose's stamp the callback ran, the age of the pose and of
    every peer message it uses, and mocap-to-command latency (from the pose's measurement stamp
    to the command's send). In direct mode (no radio: each tx straight off `tx/*`, as on a real
    network) a peer message's age is the time since it arrived, on this robot's own clock."""

    # The lane checks its poses and writes its tx records (agent.lane); the step and the rest
    # stay in _step_on_pose, which samples their timings.
    lane_callbacks = False

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.event_driven = True  # direct mode too: the pose drives the step
        self.round = _Pace()
        self.samples: dict[str, list[float]] = {
            "wake_after_pose_ms": [],  # to the pose's callback
            "period_ms": [],
            "peer_age_ms": [],
            "mocap_to_cmd_ms": [],
            "wake_to_cmd_ms": [],  # the agent's own part of mocap_to_cmd
            "peers_per_step": [],  # how many peers' messages each step used
            # From the pose's stamp to its arrival in this process (Zenoh's callback): the
            # network's and the mocap source's part of wake_after_pose_ms.
            "pose_arrival_ms": [],
        }
        self.bundle_tick = -1  # the newest bundle decoded
        self.heard_peers = self.core.no_peers()  # its peers, with their stamps
        self.heard_oldest = float("inf")  # the stamp of the oldest of heard_peers
        # (when, message) of the next broadcast: encoded when it is sent, out of the burst of
        # command paths that follows each pose (or its record, written by the lane already)
        self.tx_due: tuple[float, msg.Tx | bytes] | None = None
        self.sampling = False  # off until warmup_s after the first pose

    @staticmethod
    def _tx_inbox(keys: Keys, signer):
        inbox = LatestBySender(keys, "tx", signer)
        return inbox, inbox.on_sample

    def _sample(self, name: str, values) -> None:
        if not self.sampling:
            return
        bucket = self.samples[name]
        if len(bucket) < 20_000:  # bounded: a long run keeps its first 20k of each
            bucket.extend(values)

    def _take_bundle(self) -> None:
        """Decode the newest bundle into heard_peers (any tick: freshness is judged by each
        message's age when it is used)."""
        self.bundle_tick, payload = self.rx.latest()
        self.heard_peers = peers = self._peers(payload, None)
        # The oldest message's stamp: while it is fresh, every one of them is.
        self.heard_oldest = float(peers.stamps.min()) if len(peers.ids) else float("inf")

    def _peers_now(self, woke: float, max_age_s: float) -> msg.TxBatch:
        """The peers to step with at `woke`: no older than max_age_s."""
        if self.roster is not None:  # direct: by arrival on this robot's clock
            got = self.heard.fresh_items(max_age_s)
            got.pop(self.id, None)
            senders = list(got)
            peers = self._decode_peers([p for _, p in got.values()], ANY_TICK, senders, oldest=0)
            arrived = {sender: at for sender, (at, _) in got.items()}
            age = woke - np.array([arrived[j] for j in peers.ids.tolist()], dtype=float)
            self._sample("peer_age_ms", (age[age <= max_age_s] * 1e3).tolist())
        else:
            if self.rx.newest > self.bundle_tick:  # a bundle came with the pose: use it
                self._take_bundle()
            peers = self.heard_peers
            if woke - self.heard_oldest <= max_age_s:  # all fresh (or none): the usual case
                return peers
            age = woke - peers.stamps  # their ages are sampled after the command
        fresh = age <= max_age_s
        self.counters["stale"] = self.counters.get("stale", 0) + int((~fresh).sum())
        return peers.take(fresh) if not fresh.all() else peers

    def _broadcast_due(self, now: float, force: bool = False) -> None:
        if self.tx_due is not None and (force or now >= self.tx_due[0] - TX_SLACK_S):
            tx = self.tx_due[1]
            self.pub_tx.put(tx if isinstance(tx, bytes) else msg.seal(msg.encode(tx), self.signer))
            self.tx_due = None

    def _period_s(self) -> float:
        return 1.0 / self.settings.rate_hz

    def _supervise(self, max_ticks: int | None, start_tick: int) -> None:
        """Until the pose of tick max_ticks − 1 (or max_ticks poses) is handled, from the
        freshest pose at or after start_tick (a restarted agent rejoins there). The callbacks
        step; this thread sends the broadcasts when they are due, brakes when the pose is
        stale (the watchdog goes by when the last pose arrived, on this robot's clock: a real
        mocap system stamps poses with its own) and leaves when no pose came for first_wait_s
        (none yet) or gone_s."""
        r, s = self.round, self.settings
        period = self._period_s()
        with self.lock:
            r.max_ticks, r.start_tick, r.phase = max_ticks, start_tick, "running"
            r.last_pose_at = r.last_step = time.monotonic()
            self._advance()  # a pose that came before the loop began
        while True:
            with self.lock:
                if r.phase == "done" or self.stop.is_set():
                    break
                now = time.monotonic()
                self._broadcast_due(now)
                if r.k > 0 and now >= r.brake_at:  # the pose is stale: brake
                    if not r.braking:
                        self.counters["watchdog"] += 1
                        r.braking = True
                        # The last command has stood since the last pose: where it has taken
                        # the robot is where the braking starts from.
                        stood = round((now - r.last_pose_at) / period)
                        self.vel_est = self.vel_est + self.last_accel * stood * s.dt_s
                    if np.abs(self.vel_est).max() > STANDSTILL_M_S:
                        self.brake(self.last_pose_tick + 1)  # in its stead
                    # Once the estimate is at a standstill the agent says no more: its last
                    # brake runs out and the robot stops by itself (the sim server brakes a
                    # robot with no fresh command, as a vehicle does whose setpoints stop).
                    r.brake_at = now + period
                leave_at = r.last_pose_at + (s.first_wait_s if r.k == 0 else s.gone_s)
                if now >= leave_at:
                    break  # never started, or gone for good (bounded)
                # The next broadcast's time: its own, or a period after the last one's (poses
                # come once a period; a pose whose broadcast is due before wakes this thread).
                tx_at = self.tx_due[0] if self.tx_due is not None else r.tx_guess
                due = [now + 0.25, leave_at, r.brake_at]  # a stop is seen within 0.25 s
                if tx_at > now:
                    due.append(tx_at)
                r.sleep_until = min(due)
            self.wake.wait(max(0.0, r.sleep_until - now))
            self.wake.clear()

    def _advance(self) -> None:
        """What a message that came lets the loop do (the lock held): step on a new pose, or
        decode a new bundle."""
        r = self.round
        if r.phase != "running":  # not before the loop has begun, nor after
            return
        if self.stop.is_set() or (r.max_ticks is not None and r.k >= r.max_ticks):
            r.phase = "done"
            self.wake.set()
            return
        if self.mocap.newest > r.pose_tick:
            self._step_on_pose()
        elif self.roster is None and self.rx.newest > self.bundle_tick:
            self._take_bundle()

    def _step_on_pose(self) -> None:
        """The newest pose: checked, through the fault gate and the estimator, the step and its
        command; the broadcast is made ready for its time."""
        r, s, core = self.round, self.settings, self.core
        period = self._period_s()
        woke = time.monotonic()
        tick, payload = self.mocap.latest()
        r.pose_tick = tick
        lane = self.lane
        # The lane checks the pose and writes the tx record of its tick (the blocks of t − 1,
        # before the step makes t's) in one call; any other pose is decoded here.
        if lane is not None and lane.pose(payload, tick, woke, self.seq + 1):
            self.seq += 1  # the tx record's
            pose, pose_stamp = None, msg.record_stamp(payload)
        else:
            pose, _ = msg.decode(payload, "mocap", sender=msg.COORDINATOR, dim=core.dim)
            if pose is None:
                self.counters["dropped"] += 1
                return
            if not self.guard.accept(msg.COORDINATOR, pose.header.seq):
                self._count("replayed")
                return
            pose_stamp = pose.header.stamp_s
        if tick < r.start_tick:  # a restarted agent: not yet back
            return
        gate = self._gate(tick)
        if gate == "halt":
            r.phase = "done"
            self.wake.set()
            return
        if gate == "silent":
            r.last_pose_at = woke  # its watchdog is quiet too
            r.brake_at = woke + s.watchdog_ticks * period
            return
        r.k += 1
        if r.k == 1:
            r.sample_from = woke + s.warmup_s
        self.sampling = woke >= r.sample_from
        r.braking, r.last_pose_at = False, woke
        r.brake_at = woke + s.watchdog_ticks * period
        last_step, r.last_step = r.last_step, woke
        if pose is None:  # the lane's: its pose, and the tx record to send
            pos, vel, tx = lane.pos.copy(), lane.vel.copy(), bytes(lane.tx)
            self.vel_est = vel
        else:
            pos, vel = self._estimate(pose)
            blocks, group_blocks = core.outgoing()  # of t − 1, before the step makes t's
        peers = self._peers_now(woke, s.max_peer_age_ticks * period)
        u = core.step(pos, vel, peers)
        self._send_cmd(tick, u)
        sent = time.monotonic()
        if self.sampling:  # after the command: none of it is on its way
            self._sample("mocap_to_cmd_ms", [(sent - pose_stamp) * 1e3])
            self._sample("wake_to_cmd_ms", [(sent - woke) * 1e3])
            self._sample("wake_after_pose_ms", [(woke - pose_stamp) * 1e3])
            self._sample("pose_arrival_ms", [(self.mocap.taken_arrived - pose_stamp) * 1e3])
            if r.k > 1:
                self._sample("period_ms", [(woke - last_step) * 1e3])
            self._sample("peers_per_step", [len(peers.ids)])
            if len(peers.ids) and self.roster is None:
                self._sample("peer_age_ms", ((woke - peers.stamps) * 1e3).tolist())
        # A broadcast still waiting (a pose came early) goes now, before the new one.
        self._broadcast_due(sent, force=True)
        if pose is not None:
            tx = msg.Tx(self._header(tick), core.group, pos, vel, blocks, group_blocks)
        # At tx_phase of the period after the pose's stamp, so that a robot that stepped
        # late does not push its broadcast past the radio's window. Clamped: a mocap system
        # on another clock delays it by at most the phase, or not at all.
        phase = s.tx_phase * period
        due = woke + min(max(phase - (woke - pose_stamp), 0.0), phase)
        self.tx_due = (due, tx)
        r.tx_guess = due + period
        self.counters["ticks"] += 1
        self.last_pose_tick = tick
        if r.k % s.status_every == 0:
            self._status(tick, "running")
        last = r.max_ticks is not None and tick >= r.max_ticks - 1
        self._broadcast_due(time.monotonic(), force=last)  # due already (it stepped late): now
        if last:
            r.phase = "done"
            self.wake.set()
        elif self.tx_due is not None and r.sleep_until > due + TX_SLACK_S:
            self.wake.set()  # the thread of `run` would sleep past the broadcast: wake it


# The most keys a TickInbox's callback keeps the parsed sender of (a swarm's robots' keys).
MAX_KEYS_KEPT = 1 << 14


class TickInbox:
    """Payloads of one kind from many senders, by tick (sim server: cmd; radio: tx). Filled by
    a Zenoh callback that only stores; the loop waits until every expected sender has spoken."""

    def __init__(self, keep_ticks: int = 8) -> None:
        # Its callbacks take the lock itself (a C call), not the condition's Python __enter__.
        self.lock = threading.Lock()
        self.cond = threading.Condition(self.lock)
        self.by_tick: dict[int, dict[int, bytes]] = {}
        self.newest_by_sender: dict[int, int] = {}  # the newest tick each sender was heard at
        self.keep_ticks = keep_ticks
        self.dropped = 0
        self._waiting = (-1, 0)  # (tick, senders expected) of the loop's current wait

    def callback(self, keys: Keys, topic: str, signer=None, strip: bool = True):
        """Files each payload under the sender its key names. With a signer, a payload without
        a valid tag is dropped here, before it could take a sender's slot; strip=False keeps the
        tag (the radio forwards tx as their senders signed them)."""

        # The sender of each key heard, parsed once (a hub hears the same N keys every tick;
        # the parse was a fifth of the callback's time). Bounded: keys beyond it are parsed.
        senders: dict[str, int | None] = {}

        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            sender = senders.get(key, -1)
            if sender == -1:
                sender = keys.robot_id(key, topic)
                if len(senders) < MAX_KEYS_KEPT:
                    senders[key] = sender
            raw = sample.payload.to_bytes()
            body = msg.open_sealed(raw, signer)
            if body is None:
                self.dropped += 1
                return
            tick = _peek_tick(body)
            if sender is None or tick is None:
                self.dropped += 1
                return
            with self.lock:
                got = self.by_tick.get(tick)
                if got is None:  # a new tick: the oldest ones go
                    got = self.by_tick[tick] = {}
                    for old in [t for t in self.by_tick if t < tick - self.keep_ticks]:
                        del self.by_tick[old]
                # The first payload per sender and tick stands: a duplicate never replaces it.
                if sender not in got:
                    got[sender] = body if strip else raw
                if tick > self.newest_by_sender.get(sender, -1):
                    self.newest_by_sender[sender] = tick
                self._maybe_wake(tick, len(got))

        return on_sample

    def fixed_sender_callback(self, sender: int, signer=None):
        """For a key with a single sender (truth): payloads are filed under `sender`."""

        def on_sample(sample: zenoh.Sample) -> None:
            self.file(sender, msg.open_sealed(bytes(sample.payload.to_bytes()), signer))

        return on_sample

    def file(self, sender: int, payload: bytes | None) -> None:
        """A payload whose tag was checked (None: it failed), filed under its tick."""
        tick = None if payload is None else _peek_tick(payload)
        if tick is None:
            self.dropped += 1
            return
        with self.lock:
            got = self.by_tick.setdefault(tick, {})
            got[sender] = payload
            self._maybe_wake(tick, len(got))

    def _maybe_wake(self, tick: int, count: int) -> None:
        """Wake the waiting loop once, when its round may be complete (not once per message:
        with 100 senders that was 100 wake-ups per tick)."""
        waiting_tick, waiting_count = self._waiting
        if tick > waiting_tick or (tick == waiting_tick and count >= waiting_count):
            self.cond.notify_all()

    def wait_newer(self, tick: int, timeout_s: float) -> tuple[int, dict[int, bytes]]:
        """Realtime: the newest tick after `tick` and its payloads, once there is one (or
        (tick, {}) at the deadline); older ticks are discarded."""
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while not any(t > tick for t in self.by_tick):
                left = deadline - time.monotonic()
                if left <= 0:
                    return tick, {}
                self._waiting = (tick + 1, 1)
                self.cond.wait(min(left, 0.02))
            self._waiting = (-1, 0)
            newest = max(self.by_tick)
            got = self.by_tick.pop(newest)
            self.by_tick = {t: v for t, v in self.by_tick.items() if t > newest}
            return newest, got

    def wait_all(
        self, tick: int, senders, timeout_s: float, stop: threading.Event | None = None
    ) -> dict[int, bytes]:
        """Payloads of `tick` once all senders have sent, or what came by the deadline (or by
        a stop).

        senders: a set, or a callable giving the current set (e.g. the robots not seen dead):
        it is asked again every 20 ms, so a robot that dies mid-round is not waited for.
        Of those, a sender that said nothing for the whole of the last round (frozen, without
        its pose, restarting) is not waited for either, until it is heard again (late or not):
        it costs the run one deadline, not one per round, and a host stall during its silence
        does not take the deadline's margin from the senders that do speak. One never heard
        yet is waited for (a run's first rounds)."""
        expected = senders if callable(senders) else (lambda: senders)
        deadline = time.monotonic() + timeout_s
        newest = self.newest_by_sender
        with self.cond:
            while True:
                want = {s for s in expected() if newest.get(s, tick) >= tick - 1}
                if want <= self.by_tick.get(tick, {}).keys():
                    break
                left = deadline - time.monotonic()
                if left <= 0 or (stop is not None and stop.is_set()):
                    break
                self._waiting = (tick, len(want))
                self.cond.wait(min(left, 0.02))
            self._waiting = (-1, 0)
            return self.by_tick.pop(tick, {})


class LatestBySender:
    """Realtime: the newest payload of each sender on `<topic>/*` and when it arrived (sim
    server: commands; radio: tx). The callback only stores (and wakes a waiting loop once its
    count is reached)."""

    def __init__(
        self, keys: Keys, topic: str, signer=None, strip: bool = True, history: int = 0
    ) -> None:
        self.keys, self.topic, self.signer, self.strip = keys, topic, signer, strip
        self.lock = threading.Lock()
        self.cond = threading.Condition(self.lock)
        self.latest: dict[int, tuple[float, bytes]] = {}
        # history > 0: each sender's last `history` payloads too, for a delay (fresh's hold_s)
        self.history = history
        self.recent: dict[int, collections.deque] = {}
        self.dropped = 0
        self._since, self._want, self._count = 0.0, 0, 0  # of the loop's current wait

    def on_sample(self, sample: zenoh.Sample) -> None:
        sender = self.keys.robot_id(str(sample.key_expr), self.topic)
        if sender is None:
            self.dropped += 1
            return
        raw = bytes(sample.payload.to_bytes())
        body = msg.open_sealed(raw, self.signer)
        if body is None:
            self.dropped += 1
            return
        now = time.monotonic()
        with self.cond:
            before = self.latest.get(sender)
            self.latest[sender] = item = (now, body if self.strip else raw)
            if self.history:
                self.recent.setdefault(sender, collections.deque(maxlen=self.history)).append(item)
            if self._want and (before is None or before[0] < self._since):
                self._count += 1  # a sender heard for the first time since the wait began
                if self._count >= self._want:
                    self.cond.notify_all()

    def wait_count_since(self, since: float, count: int, timeout_s: float) -> bool:
        """Wait (at most timeout_s) until `count` senders have sent since the monotonic time
        `since`; the callback wakes the loop when they have. False: the time ran out."""
        deadline = time.monotonic() + timeout_s
        with self.cond:
            self._since, self._want = since, count
            self._count = sum(at >= since for at, _ in self.latest.values())
            while self._count < count:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self.cond.wait(left)
            self._want = 0
            return self._count >= count

    def last_ripe(self, hold_s: float, until: float) -> float:
        """With a delay of hold_s (needs `history`): the last moment up to `until` at which a
        sender's newest deliverable payload changes, i.e. when a bundle sent by `until` is as
        fresh as it can be (now, if none changes any more)."""
        ripe = [at + hold_s for at, _ in self._newest_by(until - hold_s).values()]
        return max([time.monotonic(), *ripe])

    def _newest_by(self, arrived_by: float) -> dict[int, tuple[float, bytes]]:
        """(arrival time, payload) of each sender's newest payload that arrived by
        `arrived_by` (needs `history`)."""
        newest = {}
        with self.lock:
            for sender, items in self.recent.items():
                for item in reversed(items):
                    if item[0] <= arrived_by:
                        newest[sender] = item
                        break
        return newest

    def not_silent(self, senders: set[int], silent_s: float) -> set[int]:
        """The senders of `senders` heard within the last silent_s seconds, or never heard
        yet (a run's start): the ones worth waiting for. As in lockstep (TickInbox.wait_all),
        one that has been silent that long (frozen, without its pose, restarting) is not
        waited for until it is heard again."""
        quiet_since = time.monotonic() - silent_s
        with self.lock:
            latest = self.latest
            return {s for s in senders if s not in latest or latest[s][0] >= quiet_since}

    def fresh(self, max_age_s: float, hold_s: float = 0.0) -> dict[int, bytes]:
        """The payloads that arrived within the last max_age_s seconds. hold_s > 0 (a delay;
        needs `history`): each sender's newest payload that arrived at least hold_s ago."""
        if hold_s <= 0:
            return {k: p for k, (_, p) in self.fresh_items(max_age_s).items()}
        now = time.monotonic()
        held = self._newest_by(now - hold_s).items()
        return {sender: p for sender, (at, p) in held if now - at <= max_age_s}

    def fresh_items(self, max_age_s: float) -> dict[int, tuple[float, bytes]]:
        """(arrival time, payload) of each sender heard within the last max_age_s seconds."""
        now = time.monotonic()
        with self.lock:
            return {k: item for k, item in self.latest.items() if now - item[0] <= max_age_s}


def follow_truth(inbox: TickInbox, ticks: int, stop: threading.Event, idle_s: float = 80.0):
    """Each new truth (tick, payload) as the sim server publishes them, newest first when some
    were missed, until its last tick, a stop, or idle_s without one. The coordinator and the
    radio follow the sim server's clock this way rather than counting ticks themselves: a
    process that times out on a late truth and steps to the next tick would stay one tick out
    of phase with the sim server for the rest of the run."""
    last, quiet_since = -1, time.monotonic()
    while not stop.is_set() and last < ticks - 1:
        tick, got = inbox.wait_newer(last, 0.1)
        if not got:
            if time.monotonic() - quiet_since > idle_s:
                return
            continue
        last, quiet_since = tick, time.monotonic()
        yield tick, got.get(msg.SIM_SERVER, b"")


class LiveRobots:
    """Which robots have been seen to die: a liveliness DELETE of `alive/<id>` puts the robot
    in `gone`, a PUT (a restart) takes it out. Waiting for "all but the gone ones" rather than
    "the ones whose token has arrived" has no start-up race: a token that is still on its way
    never makes a live robot's command look missing."""

    def __init__(self, session: zenoh.Session, keys: Keys):
        self.keys = keys
        self.lock = threading.Lock()
        self.gone: set[int] = set()
        self.sub = session.liveliness().declare_subscriber(
            f"{keys.prefix}/alive/*", self._on_change, history=True
        )

    def _on_change(self, sample: zenoh.Sample) -> None:
        robot = self.keys.robot_id(str(sample.key_expr), "alive")
        if robot is None:
            return
        with self.lock:
            if sample.kind == zenoh.SampleKind.DELETE:
                self.gone.add(robot)
            else:
                self.gone.discard(robot)

    def expected(self, robots: set[int]) -> set[int]:
        """The robots of `robots` that have not been seen to die."""
        with self.lock:
            return robots - self.gone

    def close(self) -> None:
        self.sub.undeclare()
