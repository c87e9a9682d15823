"""Inboxes of the hubs: payloads of one kind from many senders, gathered by Zenoh callbacks
that only store, and waited on by a loop (the sim server's commands, the radio's tx, the
coordinator's truth, a direct-mode agent's peers), and who of a swarm is alive.
"""

from __future__ import annotations

import collections
import threading
import time

import msgpack
import zenoh

from agent import messages as msg
from agent.keys import Keys


def peek_tick(payload: bytes) -> int | None:
    """The tick of a payload without decoding it all (the loop validates it): the header keys
    come first, so a bundle of many peers is not unpacked on Zenoh's thread."""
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
            tick = peek_tick(body)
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
        tick = None if payload is None else peek_tick(payload)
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

        senders: a set, or a callable of the tick giving the set due at it (LiveRobots.due):
        it is asked again every 20 ms, so a robot that dies mid-round is not waited for.
        Of those, a sender that was due at tick − 1 too and said nothing for the whole of that
        round (a crash outside the plan that left its token, a host stall) is not waited for
        either, until it is heard again (late or not): it costs the run one deadline, not one
        per round. One never heard yet is waited for (a run's first rounds), and so is one
        that was not due at tick − 1 (it comes back from a planned fault)."""
        due = senders if callable(senders) else (lambda _tick: senders)
        deadline = time.monotonic() + timeout_s
        newest = self.newest_by_sender
        before = due(tick - 1) if tick > 0 else set()
        with self.cond:
            while True:
                want = {s for s in due(tick) if newest.get(s, tick) >= tick - 1 or s not in before}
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
        self.file(sender, body if self.strip else raw)

    def file(self, sender: int, payload: bytes) -> None:
        """A payload checked already, as the sender's newest (the sim server's ROS 2 robots)."""
        now = time.monotonic()
        with self.cond:
            before = self.latest.get(sender)
            self.latest[sender] = item = (now, payload)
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
    never makes a live robot's command look missing.

    With the run's fault plan (`plan`: anything with `silenced(tick, n)` and `taken_down()`,
    as sim.faults.Plan has), `due` says whom a lockstep round waits for from the plan and the
    tick: the tokens that planned kills and restarts withdraw do not count, only deaths
    outside the plan do."""

    def __init__(self, session: zenoh.Session, keys: Keys, plan=None):
        self.keys, self.plan = keys, plan
        self.lock = threading.Lock()
        self.gone: set[int] = set()
        self.returns: dict[int, int] = {}  # robot -> how often its token came back after a DELETE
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
            elif robot in self.gone:
                self.gone.discard(robot)
                self.returns[robot] = self.returns.get(robot, 0) + 1

    def expected(self, robots: set[int]) -> set[int]:
        """The robots of `robots` that have not been seen to die."""
        with self.lock:
            return robots - self.gone

    def due(self, robots: set[int], tick: int) -> set[int]:
        """Lockstep: the robots of `robots` that a round of `tick` waits for: those the plan
        has speak at tick, less those seen to die that no planned fault takes down."""
        plan = self.plan
        if plan is None:
            return self.expected(robots)
        with self.lock:
            crashed = self.gone - plan.taken_down() if self.gone else self.gone
        silenced = plan.silenced(tick, max(robots, default=-1) + 1) if plan.faults else ()
        return robots - crashed - set(silenced)

    def came_back(self, robot: int) -> int:
        """How often this robot's token has come back after it went (its restarts)."""
        with self.lock:
            return self.returns.get(robot, 0)

    def close(self) -> None:
        self.sub.undeclare()
