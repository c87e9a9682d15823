"""A live swarm under attack: a rogue process on the same Zenoh network floods every key with
garbage and with forged commands, poses, neighbour messages and bundles. With a swarm key no
robot obeys any of it: the run reproduces the clean in-process rollout exactly, and the
processes count what they dropped. (Slow: `make test` runs it.)"""

import threading
import time

import numpy as np
import pytest

from agent import messages as m
from agent import policy as policy_mod
from agent.keys import Keys
from agent.transport import ZenohSettings, open_session
from deploy.launch import launch
from sim.scenario import Scenario
from sim.spec import RunSpec

from .helpers import deviation_from_in_process

pytestmark = pytest.mark.slow


class Rogue:
    """Joins the run's router once it is up; until stopped, on every truth it sees (it can read
    them: authentication is not encryption) it sends each robot a forged command to drive off,
    a forged pose, forged peer messages and a forged bundle (bad tags), plus random bytes on
    every key."""

    def __init__(self, keys: Keys, n: int):
        self.keys, self.n = keys, n
        self.stop = threading.Event()
        self.thread: threading.Thread | None = None
        self.sent = 0

    def __call__(self, group) -> None:  # launch's on_poll: start once the router runs
        if self.thread is None and "router" in group.procs:
            argv = group.procs["router"].args
            endpoint = argv[argv.index("--listen") + 1]
            self.thread = threading.Thread(target=self.run, args=(endpoint,), daemon=True)
            self.thread.start()

    def run(self, endpoint: str) -> None:
        rng = np.random.default_rng(7)
        k = self.keys
        conf = ZenohSettings(connect=(endpoint,))
        with open_session(conf) as session:
            seen: list[int] = []
            session.declare_subscriber(
                k.truth,
                lambda s: seen.append(m.decode(bytes(s.payload.to_bytes())[:-32], "truth")[0]),
            )
            topics = ("cmd", "mocap", "tx", "rx", "status")
            pubs = {
                (t, i): session.declare_publisher(k.robot(t, i))
                for t in topics
                for i in range(self.n)
            }
            truth_pub = session.declare_publisher(k.truth)
            fake_tag = bytes(32)
            while not self.stop.wait(0.005):
                tick = next((t.header.tick for t in reversed(seen) if t is not None), 0)
                for i in range(self.n):
                    h = m.Header(i, tick, time.monotonic(), 2**52)
                    forged = {
                        "cmd": m.encode(m.Cmd(h, np.array([1.0, 1.0]))),
                        "mocap": m.encode(
                            m.Mocap(
                                m.Header(m.COORDINATOR, tick, time.monotonic(), 2**52),
                                np.array([50.0, 50.0]),
                                np.zeros(2),
                            )
                        ),
                        "tx": m.encode(
                            m.Tx(
                                h,
                                0,
                                np.array([0.5, 0.5]),
                                np.zeros(2),
                                np.full((3, 14), 9.0),
                                np.full((3, 2, 3), 9.0),
                            )
                        ),
                        "rx": m.encode(m.Rx(m.Header(m.RADIO, tick, time.monotonic(), 2**52), ())),
                    }
                    for topic, payload in forged.items():
                        pubs[topic, i].put(payload + fake_tag)  # a tag made without the key
                        pubs[topic, i].put(payload)  # and none at all
                    for topic in topics:
                        pubs[topic, i].put(rng.bytes(int(rng.integers(0, 900))))
                    self.sent += 14
                truth_pub.put(rng.bytes(300))

    def close(self) -> None:
        self.stop.set()
        if self.thread is not None:
            self.thread.join(timeout=10)


def attacked_run(tmp_path, key_file, ticks=300, wait_s=5.0):
    """A lockstep run of 8 robots under the rogue; returns (runtime stats, the largest deviation
    from the clean in-process rollout, messages the rogue sent)."""
    sc = Scenario(8, 2)
    # On a router the rogue reaches every process of the run. (With the launcher's default
    # hubs an agent listens on nothing: the rogue could reach the hubs only.)
    pol = str(policy_mod.shipped_path(2))
    spec = RunSpec(sc, ticks, pol, seed=3, key_file=key_file, wait_s=wait_s, network="router")
    rogue = Rogue(Keys(spec.swarm), sc.n_robots)
    try:
        res = launch(spec, tmp_path / "run", progress=False, plots=False, on_poll=rogue)
    finally:
        rogue.close()
    traj = np.load(tmp_path / "run" / "trajectory.npz")["trajectory"]
    worst = deviation_from_in_process(spec, traj)
    return res["runtime"], worst, rogue.sent


def test_forged_and_garbage_messages_are_never_obeyed(tmp_path):
    key = tmp_path / "swarm.key"
    key.write_bytes(b"a-test-swarm-key-of-32-bytes-ok!")
    rt, worst, sent = attacked_run(tmp_path, str(key))
    assert sent > 10_000  # it was there, all along
    assert rt["missed_commands"] == 0 and rt["unauthenticated_dropped"] > 1000
    assert worst < 1e-6  # not one forged command, pose or neighbour message was used


def test_without_a_key_the_same_rogue_takes_over(tmp_path):
    """The attack is real: with no swarm key the forged messages are obeyed."""
    _, worst, _ = attacked_run(tmp_path, None, ticks=20, wait_s=1.0)
    assert worst > 0.1


def test_a_bad_key_file_is_refused_before_anything_starts(tmp_path):
    from agent.errors import ConfigError

    spec = RunSpec(
        Scenario(4, 2), 10, str(policy_mod.shipped_path(2)), key_file=str(tmp_path / "no")
    )
    with pytest.raises(ConfigError, match="swarm key: cannot read"):
        launch(spec, tmp_path / "run", progress=False, plots=False)
    short = tmp_path / "short.key"
    short.write_bytes(b"tiny")
    with pytest.raises(ConfigError, match="too short"):
        launch(RunSpec(Scenario(4, 2), 10, spec.policy, key_file=str(short)), tmp_path / "r2")
