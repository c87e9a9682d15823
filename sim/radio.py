"""The simulated radio: the only path between agents in simulation.

Lockstep: once it holds truth(t) and every agent's tx(t) (or the deadline passed), it sends each
agent i one bundle `rx/<i>` with the raw tx payloads of the peers j with ‖r_i − r_j‖ < R at t.
With a delay of d ticks the bundle of tick t carries the tx of tick t − d (range still judged
at t, when the message arrives); with a loss rate p each delivery j -> i is dropped with
probability p, independently (drawn from the seed and the tick).

Realtime: on each truth, a bundle per agent of its in-range peers' newest tx; with a delay of
d ms (or a radio_delay fault of k ticks: k periods), each peer's newest tx that arrived at
least that long before.
"""

from __future__ import annotations

import itertools
import threading
import time

import numpy as np
import zenoh

from agent import messages as msg
from agent.features import squared_distances
from agent.inbox import LatestBySender, LiveRobots, TickInbox, follow_truth
from agent.keys import Keys
from agent.transport import round_qos
from sim.faults import Plan, radio_loss
from sim.faults.base import tick_rng

# Realtime: how long after a truth the radio waits for the live agents' tx before it delivers
# (a fraction of the period; it delivers at once when all have come). Agents broadcast a quarter
# period after the pose's stamp (LoopSettings.tx_phase), and the window must also take the tx of
# the robots that step last.
REALTIME_WINDOW = 0.7
# Realtime: an agent whose last tx is older than this many periods (it broadcasts once a period)
# is not waited for until it is heard again, so a frozen robot does not hold every bundle back to
# the window's end.
REALTIME_SILENT_PERIODS = 1.5
# Realtime with a delay: the tx kept per sender to find the newest one old enough (a delay is
# below max_peer_age_ticks periods, and an agent broadcasts once a period).
REALTIME_HISTORY = 32
# With a delay, a pose's bundles go out once the freshest tx they can carry have been held
# long enough, but no later than this much of a period after the pose: a tx that ripens later
# waits for the next pose's bundles.
REALTIME_DELAY_WINDOW = 0.95


class Radio:
    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        n_robots: int,
        radius_m: float,
        delay_ticks: int = 0,
        loss: float = 0.0,
        seed: int = 0,
        realtime: bool = False,
        signer: msg.Signer | None = None,
        plan: Plan | None = None,
        delay_s: float = 0.0,
    ):
        self.signer, self.plan = signer, plan or Plan()
        self.keys, self.n, self.radius_m = keys, n_robots, radius_m
        self.delay_ticks, self.loss = delay_ticks, loss
        self.delay_s = delay_s  # realtime: each tx held this long before a bundle carries it
        self.seed = seed
        self.tx = TickInbox()  # lockstep: tx by tick
        # realtime: the newest tx of each sender, and its last REALTIME_HISTORY for a delay
        # (delay_s, or a radio_delay fault). Both keep each tx as its sender signed it.
        history = REALTIME_HISTORY if realtime else 0
        self.latest = LatestBySender(keys, "tx", signer, strip=False, history=history)
        on_tx = self.latest.on_sample if realtime else self.tx.callback(keys, "tx", signer, False)
        self.truth = TickInbox()
        self.subs = [
            session.declare_subscriber(keys.all_robots("tx"), on_tx),
            session.declare_subscriber(
                keys.truth, self.truth.fixed_sender_callback(msg.SIM_SERVER, signer)
            ),
        ]
        qos = round_qos()
        self.pubs = [session.declare_publisher(keys.robot("rx", i), **qos) for i in range(n_robots)]
        self.live = LiveRobots(session, keys, self.plan)
        self.token = session.liveliness().declare_token(keys.service_alive("radio"))
        self.stop = threading.Event()
        self.seq = msg.first_seq()
        self.delivered = 0
        self.lost = 0
        self.waited_out = 0  # rounds delivered at the end of the wait, some awaited tx missing

    def run(self, ticks: int, wait_s: float, first_wait_s: float = 60.0) -> None:
        """Lockstep: for each truth the sim server publishes, the tx of that tick (waited for
        half the round's deadline at most: a silent agent must not make every bundle, and so
        every command, miss the sim server's deadline), delivered after the delay."""
        everyone = set(range(self.n))
        history: dict[int, dict[int, bytes]] = {}  # tick -> sender -> tx payload
        for t, payload in follow_truth(self.truth, ticks, self.stop, idle_s=first_wait_s + 20):
            truth, _ = msg.decode(payload, "truth", sender=msg.SIM_SERVER)
            # Who hears whom at t, worked out while the agents make their tx (not after the
            # last one came, when every agent waits for its bundle).
            if truth is not None:
                near, heard = self._links(t, truth)
                links = near, heard, heard.tolist()  # the rows, if every agent's tx comes
            waiting_since = time.monotonic()
            history[t] = self.tx.wait_all(
                t, lambda tick: self.live.due(everyone, tick), wait_s / 2, self.stop
            )
            self.waited_out += time.monotonic() - waiting_since >= wait_s / 2
            delay = self.plan.delay_ticks(t, self.delay_ticks)
            sent = history.get(t - delay, {})
            for old in [k for k in history if k < t - 16]:  # the longest delay a plan may ask
                del history[old]
            if truth is not None:
                self._deliver(t, truth, sent, links)

    def run_realtime(self, ticks: int, wait_s: float, max_age_s: float, period: float) -> None:
        """Realtime: on each new truth, every agent gets a bundle of the freshest tx (at most
        max_age_s old) of the peers in range, sent once the live agents' tx of that pose have
        arrived or REALTIME_WINDOW of a period has passed. With delay_s, each peer's newest tx
        that arrived at least delay_s before, sent once the freshest of those are ripe (by
        REALTIME_DELAY_WINDOW of a period); without, the network's own is the delay."""
        for t, payload in follow_truth(self.truth, ticks, self.stop, idle_s=60.0):
            arrived = time.monotonic()
            truth, _ = msg.decode(payload, "truth", sender=msg.SIM_SERVER)
            if truth is not None:
                # This pose's tx are those since it was sent (the sim server's stamp: the same
                # machine's monotonic clock), also those that came before this loop took it.
                sent = min(arrived, truth.header.stamp_s)
                live = self.live.expected(set(range(self.n)))
                speaking = self.latest.not_silent(live, REALTIME_SILENT_PERIODS * period)
                if not self.latest.wait_count_since(sent, len(speaking), REALTIME_WINDOW * period):
                    self.waited_out += 1
                # The delay: delay_s, or a radio_delay fault's ticks as periods.
                hold_s = max(self.delay_s, self.plan.delay_ticks(t, 0) * period)
                if hold_s > 0:  # wait until the freshest tx this pose's bundles can carry are ripe
                    due = self.latest.last_ripe(hold_s, sent + REALTIME_DELAY_WINDOW * period)
                    if self.stop.wait(max(0.0, due - time.monotonic())):
                        return
                self._deliver(t, truth, self.latest.fresh(max_age_s, hold_s=hold_s))

    def _links(self, t: int, truth: msg.Truth) -> tuple[np.ndarray, np.ndarray]:
        """(near, heard): who is within R of whom at truth(t), and who hears whom of those
        (partitions cut, losses drawn), robots i by j."""
        # ‖r_i − r_j‖ < R as the in-process GNN judges it (dist2 < R², one coordinate at a
        # time), so both see the same neighbours to the last bit.
        near = squared_distances(truth.pos[None])[0] < self.radius_m * self.radius_m
        np.fill_diagonal(near, False)
        heard = near.copy()
        cut = self.plan.cut_links(t, self.n)
        if cut is not None:  # a partition: the two sides do not hear each other
            heard &= ~cut
        rates = self.plan.link_loss(t, self.n, self.loss)
        if rates.any():
            heard = radio_loss.drop(heard, rates, tick_rng(self.seed, t))
        return near, heard

    def _deliver(self, t: int, truth: msg.Truth, sent: dict[int, bytes], links=None) -> None:
        """One bundle per agent: the payloads in `sent` of the peers within R at truth(t)
        (`links`: _links of it and heard's rows as lists, if worked out already)."""
        near, heard, rows = (*self._links(t, truth), None) if links is None else links
        senders = sorted(j for j in sent if 0 <= j < self.n)
        self.lost += int((near & ~heard)[:, senders].sum())
        if rows is None or len(senders) < self.n:  # rows as long as the senders
            rows = heard[:, senders].tolist()
        payloads = [sent[j] for j in senders]
        stamp, signer = truth.header.stamp_s, self.signer
        sizes = set(map(len, payloads))
        size = sizes.pop() if len(sizes) == 1 else None  # every bundle's payloads: one size
        for i, row in enumerate(rows):
            peers = tuple(itertools.compress(payloads, row))
            self.seq += 1
            bundle = msg.encode_rx(msg.RADIO, t, stamp, self.seq, peers, size)
            self.pubs[i].put(msg.seal(bundle, signer))
            self.delivered += len(peers)

    def close(self) -> None:
        self.live.close()
        self.token.undeclare()
        for s in self.subs:
            s.undeclare()
