"""An observer of a running swarm: what the live view, the recorder and `zenswarm top` see.

It is one more Zenoh subscriber of the swarm's keys and nothing else: it publishes nothing and
no member waits for it. A recording's observer subscribes to truth, mocap, tx, cmd, status and
faults (never the bundles on `rx/*`); the view's to truth, status and faults, and to the poses
only where there is no truth. Samples wait in Zenoh's own channel queues, filled by Zenoh's
threads without Python's lock; a worker thread (at SCHED_IDLE when `idle`) decodes them,
checks each message's swarm key where the swarm has one (a forged or malformed message is
counted, never shown), keeps the swarm's state (`SwarmState`) and hands every message to the
sinks.

Positions come from the sim server's truth where there is one (a simulated run), else from
each robot's motion-capture pose (a swarm of real robots).
"""

from __future__ import annotations

import collections
import os
import threading
import time
from dataclasses import dataclass, field

import numpy as np
import zenoh

from agent import messages as msg
from agent.keys import Keys
from sim.spec import RunSpec

# What the observer subscribes to: everything a recording keeps, or what the live view and
# `top` need (poses, commands, statuses), leaving out the broadcasts with their blocks.
# The view's leave out the commands too (one message a robot and tick, which on a small
# machine cost the swarm's throughput, docs/view.md), and the poses once a truth holds them.
TOPICS = {"all": ("mocap", "tx", "cmd", "status"), "view": ("mocap", "status")}
QUEUE_MAX = 500_000  # a recording's samples waiting per subscription (then Zenoh waits)
VIEW_QUEUE = 4096  # the view's, per subscription (then the oldest go)
BURST = 256  # samples taken from one subscription before the next one's
POLL_S = 0.005  # the worker's sleep when every queue is empty
TRUTH_GRACE_S = 1.0  # poses are the positions once this long has passed without a truth
TRAIL_POINTS = 30  # positions kept per robot for its trail,
TRAIL_EVERY = 5  # one every this many ticks (30 × 5 ticks: 7.5 s at 20 Hz)


@dataclass
class RobotHealth:
    """One robot as its messages show it. Ages and rates are on this observer's clock."""

    state: str = "unknown"  # its last status: running, braking, ...
    counters: dict = field(default_factory=dict)  # its last status's
    last_pose_s: float | None = None  # its pose (mocap), or the truth that holds it
    last_status_s: float | None = None
    last_cmd_s: float | None = None
    last_tx_s: float | None = None
    cmd_tick: int = -1
    cmds: int = 0
    cmd_times: collections.deque = field(default_factory=lambda: collections.deque(maxlen=40))
    # (arrival [s], its steps so far) of its last statuses
    status_ticks: collections.deque = field(default_factory=lambda: collections.deque(maxlen=3))

    def loop_hz(self, now_s: float) -> float:
        """Its steps per second: from the commands heard (none in the last 2 s: 0), or where
        the observer does not hear commands, from the step counts of its last statuses (none
        in the last 10 s: 0)."""
        t = self.cmd_times
        if len(t) >= 2:
            return 0.0 if now_s - t[-1] > 2.0 else (len(t) - 1) / max(t[-1] - t[0], 1e-9)
        st = self.status_ticks
        if len(st) < 2 or now_s - st[-1][0] > 10.0:
            return 0.0
        return (st[-1][1] - st[0][1]) / max(st[-1][0] - st[0][0], 1e-9)

    def own_misses(self) -> int:
        """The rounds it came late to and the ticks it stayed silent, as it counts them."""
        c = self.counters
        return int(c.get("late_rounds", 0)) + int(c.get("silent_ticks", 0))


@dataclass(frozen=True)
class CmdVelSample:
    """One robot's cmd_vel as it travelled: its ROS topic, its type (agent.ros2.CmdVel: name,
    definition, rosbags store), (v [m/s], ω [rad/s]), its header stamp [ns] (TwistStamped) and
    the CDR bytes."""

    topic: str
    cmd: object  # agent.ros2.CmdVel
    v_mps: float
    w_radps: float
    stamp_ns: int | None
    cdr: bytes


class SwarmState:
    """What the observer knows: each robot's latest position (and heading), trail and health,
    the swarm's tick, the faults in force and the messages dropped."""

    def __init__(self, spec: RunSpec):
        sc = spec.scenario
        self.spec, self.n, self.dim = spec, sc.n_robots, sc.dim
        self.groups = sc.groups
        self.pos = np.full((self.n, self.dim), np.nan)
        self.heading: np.ndarray | None = None  # (N,) [rad] for models that have one
        self.tick = -1  # the latest tick whose positions are known
        self.first_tick: int | None = None  # the first one this observer saw
        self.has_truth = False
        self.first_pose_s: float | None = None
        self.robots = [RobotHealth() for _ in range(self.n)]
        self.trails = [collections.deque(maxlen=TRAIL_POINTS) for _ in range(self.n)]
        self.faults = []  # the live faults (parsed once, on each change: the setter)
        self.dropped = collections.Counter()  # why -> count
        self.hears_commands = True  # the observer subscribes to the commands

    def missed(self, robot: int) -> int:
        """Where the observer hears commands: the ticks since its first one, before the current
        tick (whose commands may still be on their way), that this robot sent none for.
        Elsewhere the robot's own count (RobotHealth.own_misses)."""
        h = self.robots[robot]
        if not self.hears_commands:
            return h.own_misses()
        if self.first_tick is None:
            return 0
        return max(0, self.tick - self.first_tick - h.cmds)

    @property
    def faults(self) -> list:
        """The faults injected live (`zenswarm fault`), as the sim server lists them."""
        return self._faults

    @faults.setter
    def faults(self, faults: list) -> None:
        from sim.faults import parse

        self._faults = faults
        try:
            self._live = parse(
                [{k: v for k, v in r.items() if v is not None} for r in faults], self.n
            )
        except Exception:  # a live list this observer cannot read: the plan alone
            self._live = ()

    @property
    def at_last_tick(self) -> bool:
        """The swarm has reached the run's last tick (of the steps the run has)."""
        return self.tick >= self.spec.ticks - 1

    def fault_kinds(self) -> list[list[str]]:
        """Per robot, the kinds of the faults whose window holds the current tick and that hit
        it: the swarm file's plan and the faults injected live (`zenswarm fault`)."""
        out: list[list[str]] = [[] for _ in range(self.n)]
        for f in (*self.spec.plan.faults, *self._live):
            if f.active(self.tick):
                for i in range(self.n):
                    if f.hits(i):
                        out[i].append(str(getattr(f.kind, "value", f.kind)))
        return out

    def _near(self) -> np.ndarray:
        """(N, N) which robots of known position are within R of each other (the radio's
        links), no robot of itself."""
        from sim.metrics import distances

        ok = np.isfinite(self.pos).all(axis=1)
        d = distances(np.nan_to_num(self.pos)[None])[0]
        near = (d < self.spec.scenario.radius_m) & ok[:, None] & ok[None, :]
        np.fill_diagonal(near, False)
        return near

    def peers(self) -> np.ndarray:
        """(N,) how many robots are within R of each."""
        return self._near().sum(axis=1)

    def links(self) -> list[tuple[int, int]]:
        """The pairs (i < j) within R of each other."""
        i, j = np.nonzero(np.triu(self._near()))
        return list(zip(i.tolist(), j.tolist(), strict=True))

    def metrics(self) -> dict:
        """The task's metrics of the current positions (evaluate's names), {} before any."""
        from sim.metrics import evaluate

        if not np.isfinite(self.pos).all():
            return {}
        return {k: float(v[0]) for k, v in evaluate(self.pos[None], self.spec.scenario).items()}

    def health(self, now_s: float) -> list[dict]:
        """One row per robot: group, state, loop rate, peers in range, message ages, missed
        commands, watchdog trips."""
        peers, faults = self.peers(), self.fault_kinds()

        def age(t):
            return None if t is None else round((now_s - t) * 1e3, 1)

        rows = []
        for i, h in enumerate(self.robots):
            rows.append(
                {
                    "id": i,
                    "group": int(self.groups[i]),
                    "state": h.state,
                    "loop_hz": round(h.loop_hz(now_s), 2),
                    "peers": int(peers[i]),
                    "pose_age_ms": age(h.last_pose_s),
                    "status_age_ms": age(h.last_status_s),
                    "cmd_age_ms": age(h.last_cmd_s),
                    "tx_age_ms": age(h.last_tx_s),
                    "missed": self.missed(i),
                    "watchdog": int(h.counters.get("watchdog", 0)),
                    "dropped": int(h.counters.get("dropped", 0)),
                    "faults": faults[i],
                }
            )
        return rows

    def _at(self, tick: int) -> None:
        self.tick = tick
        if self.first_tick is None:
            self.first_tick = tick

    def _set_pos(self, i: int, p: np.ndarray, tick: int) -> None:
        self.pos[i] = p
        if tick % TRAIL_EVERY == 0 or not self.trails[i]:
            self.trails[i].append(p.copy())

    def apply(self, kind: str, robot: int | None, m, now_s: float) -> bool:
        """Take one decoded message (a cmd_vel's needs none); True when it moved the swarm to
        a new tick."""
        if kind == "truth":
            self.has_truth = True
            if m.header.tick <= self.tick:
                return False
            self._at(m.header.tick)
            for i in range(self.n):
                self._set_pos(i, m.pos[i], m.header.tick)
                self.robots[i].last_pose_s = now_s
            self.heading = m.heading
            return True
        h = self.robots[robot]
        if kind == "mocap":
            if self.first_pose_s is None:
                self.first_pose_s = now_s
            # Poses make the swarm's ticks only where no truth comes: a simulated run's truth
            # of a tick may reach the observer after its first poses.
            if not self.has_truth and now_s - self.first_pose_s >= TRUTH_GRACE_S:
                h.last_pose_s = now_s
                self._set_pos(robot, m.pos, m.header.tick)
                if m.heading is not None:
                    if self.heading is None:
                        self.heading = np.zeros(self.n)
                    self.heading[robot] = float(np.arctan2(m.heading[1], m.heading[0]))
                if m.header.tick > self.tick:
                    self._at(m.header.tick)
                    return True
        elif kind in ("cmd", "cmd_vel"):
            h.last_cmd_s = now_s
            # a command of a new tick counts (a ROS 2 robot's cmd_vel has no tick: each one does)
            if kind == "cmd_vel" or m.header.tick != h.cmd_tick:
                h.cmds += 1
                h.cmd_times.append(now_s)
                if kind == "cmd":
                    h.cmd_tick = m.header.tick
        elif kind == "tx":
            h.last_tx_s = now_s
        elif kind == "status":
            h.state, h.counters, h.last_status_s = m.state, dict(m.counters), now_s
            h.status_ticks.append((now_s, int(m.counters.get("ticks", 0))))
        return False


class Observer:
    """Subscribes to a swarm on an open session and feeds `sinks` from a worker thread.

    Each sink may have `on_message(kind, robot, message, stamp_ns)` (every decoded message,
    stamp_ns when the worker took it, wall clock), `on_tick(state, stamp_ns)` (the swarm at a new
    tick) and `on_faults(faults, stamp_ns)`. A sink that raises is reported once and dropped:
    a display never stops the observer."""

    def __init__(
        self,
        spec: RunSpec,
        session,
        sinks=(),
        signer: msg.Signer | None = None,
        topics: str = "all",
        idle: bool = False,
    ):
        self.spec, self.session, self.signer = spec, session, signer
        self.keys = Keys(spec.swarm)
        self.state = SwarmState(spec)
        self.sinks = list(sinks)
        self.lock = threading.Lock()  # the state, between the worker and readers (top)
        self.idle = idle
        # Samples wait in Zenoh's own queues, which its threads fill without Python's lock:
        # a recording's never drop (and block the swarm only when a whole QUEUE_MAX waits),
        # the view's drop their oldest when the observer falls behind.
        self._channel = (
            (lambda: zenoh.handlers.FifoChannel(QUEUE_MAX))
            if topics == "all"
            else (lambda: zenoh.handlers.RingChannel(VIEW_QUEUE))
        )
        self._subs: list[tuple[str, object]] = []
        self._replies: list = []  # the faults in force when it started
        self.ended = threading.Event()  # the run's last tick has been seen
        self._stop = threading.Event()
        for topic in TOPICS[topics]:
            self._subscribe(self.keys.all_robots(topic), topic)
        self.state.hears_commands = "cmd" in TOPICS[topics]
        self._lazy_mocap = topics == "view"  # dropped at the first truth
        self._subscribe(self.keys.truth, "truth")
        self._subscribe(self.keys.fault_active, "faults")
        self.cmd_vel = None
        if spec.backend == "ros2":  # the robots' commands are their ROS 2 cmd_vel
            from agent import ros2

            config = spec.ros2_config
            self.cmd_vel = ros2.CmdVel(config)
            n = spec.scenario.n_robots
            self.cmd_vel_of = {ros2.cmd_vel_key(config, self.cmd_vel, r): r for r in range(n)}
            self._subscribe(ros2.every_cmd_vel_key(config, self.cmd_vel), "cmd_vel")
        self._idle_now = threading.Event()  # set by the worker when its queues are empty
        self._worker = threading.Thread(target=self._work, name="observer", daemon=True)
        self._worker.start()
        self._ask_faults()

    def _subscribe(self, key: str, kind: str) -> None:
        self._subs.append((kind, self.session.declare_subscriber(key, self._channel())))

    def _unsubscribe(self, kind: str) -> None:
        for k, sub in [ks for ks in self._subs if ks[0] == kind]:
            sub.undeclare()
            self._subs.remove((k, sub))

    def _ask_faults(self) -> None:
        """The faults already in force when the observer starts (the sim server answers)."""
        try:
            for reply in self.session.get(self.keys.fault_active, timeout=1.0):
                if reply.ok is not None:
                    self._replies.append(reply.ok.payload.to_bytes())
        except Exception:  # no sim server (a swarm of real robots): no faults to ask for
            pass

    def _work(self) -> None:
        if self.idle:  # this thread alone: Zenoh's keep taking the swarm's samples at once
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
        while not self._stop.is_set():
            got = 0
            while self._replies:
                self._handle("faults", self.keys.fault_active, self._replies.pop(0), time.time_ns())
            for kind, sub in list(self._subs):
                if (kind, sub) not in self._subs:  # undeclared meanwhile (_unsubscribe)
                    continue
                for _ in range(BURST):
                    sample = sub.try_recv()
                    if sample is None:
                        break
                    got += 1
                    payload = sample.payload.to_bytes()
                    self._handle(kind, str(sample.key_expr), payload, time.time_ns())
            if got:
                self._idle_now.clear()
            else:
                self._idle_now.set()
                self._stop.wait(POLL_S)

    def _handle(self, kind: str, key: str, payload: bytes, stamp_ns: int) -> None:
        st = self.state
        if kind == "cmd_vel":
            self._cmd_vel(key, payload, stamp_ns)
            return
        body = msg.open_sealed(payload, self.signer)
        if body is None:
            st.dropped["forged"] += 1
            return
        if kind == "faults":
            self._faults(body, stamp_ns)
            return
        robot = None if kind == "truth" else self.keys.robot_id(key, kind)
        if kind != "truth" and (robot is None or robot >= st.n):
            st.dropped["unknown robot"] += 1
            return
        # a pose is the coordinator's message about the robot its key names
        sender = msg.COORDINATOR if kind == "mocap" else robot
        m, why = msg.decode(body, kind, sender=sender, dim=st.dim)
        if m is None:
            st.dropped[why] += 1
            return
        if kind == "truth" and self._lazy_mocap:  # a simulated run: its truth has every pose
            self._lazy_mocap = False
            self._unsubscribe("mocap")
        now_s = stamp_ns * 1e-9
        with self.lock:
            new_tick = st.apply(kind, robot, m, now_s)
        self._tell("on_message", kind, robot, m, stamp_ns)
        if new_tick:
            with self.lock:
                self._tell("on_tick", st, stamp_ns)
            if st.at_last_tick:
                self.ended.set()

    def _cmd_vel(self, key: str, payload: bytes, stamp_ns: int) -> None:
        """A robot's ROS 2 cmd_vel (CDR, no swarm key: the robot's own protocol): decoded with
        rosbags; sinks get `CmdVelSample`."""
        st = self.state
        robot = self.cmd_vel_of.get(key)
        if robot is None:
            st.dropped["cmd_vel of no robot of ours"] += 1
            return
        try:
            v, w, stamp = self.cmd_vel.decode(payload)
        except ValueError:
            st.dropped["not a cmd_vel"] += 1
            return
        with self.lock:
            st.apply("cmd_vel", robot, None, stamp_ns * 1e-9)
        sample = CmdVelSample(
            self.cmd_vel.config.topic_of(robot), self.cmd_vel, v, w, stamp, payload
        )
        self._tell("on_message", "cmd_vel", robot, sample, stamp_ns)

    def _faults(self, body: bytes, stamp_ns: int) -> None:
        import json

        try:
            faults = json.loads(body)
        except ValueError:
            self.state.dropped["malformed faults"] += 1
            return
        if isinstance(faults, list) and faults != self.state.faults:
            self.state.faults = faults
            self._tell("on_faults", faults, stamp_ns)

    def _tell(self, what: str, *args) -> None:
        for sink in list(self.sinks):
            fn = getattr(sink, what, None)
            if fn is None:
                continue
            try:
                fn(*args)
            except Exception as exc:
                print(f"observer: {type(sink).__name__} failed ({exc!r}); dropped", flush=True)
                self.sinks.remove(sink)

    def drain(self, timeout_s: float = 2.0) -> bool:
        """Wait until the worker has found its queues empty after this call (or timeout_s);
        False on the timeout."""
        self._idle_now.clear()
        return self._idle_now.wait(timeout_s)

    def close(self, drain_s: float = 2.0) -> None:
        """Handle what has arrived (within drain_s), then stop."""
        self.drain(drain_s)
        self._stop.set()
        self._worker.join(timeout=5.0)
        for _, sub in self._subs:
            sub.undeclare()
        self._subs = []
