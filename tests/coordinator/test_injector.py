"""The coordinator: every robot's pose from each truth the sim server publishes, once, and none
from a truth older than one already published, whether it publishes from its loop (lockstep) or
from the truth's Zenoh callback (realtime)."""

import threading
import time

import numpy as np
import pytest

from agent import messages as m
from agent.keys import Keys
from agent.transport import ZenohSettings, open_session
from coordinator.injector import Coordinator
from deploy.processes import wait_until


def _wait(predicate) -> bool:
    return wait_until(predicate, 3.0, poll_s=0.005)


@pytest.mark.parametrize("at_once", [False, True], ids=["loop", "at once"])
def test_each_truth_gives_every_robot_its_pose_once_and_an_older_truth_none(at_once):
    keys, n = Keys("co"), 3
    got: list[tuple[int, int, list[float]]] = []  # (robot, tick, position)

    def on_pose(sample) -> None:
        robot = int(str(sample.key_expr).rsplit("/", 1)[1])
        pose, why = m.decode(bytes(sample.payload.to_bytes()), "mocap", m.COORDINATOR, 2)
        assert why is None
        got.append((robot, pose.header.tick, pose.pos.tolist()))

    def positions(t: int) -> np.ndarray:
        return np.arange(2.0 * n).reshape(n, 2) + 10.0 * t

    # A session of its own, linked to nothing: the messages stay in this process.
    with open_session(ZenohSettings(mode="peer")) as session:
        sub = session.declare_subscriber(keys.all_robots("mocap"), on_pose)
        coordinator = Coordinator(session, keys, n, 2, at_once=at_once)
        truth = session.declare_publisher(keys.truth)

        def publish(t: int) -> None:
            header = m.Header(m.SIM_SERVER, t, time.monotonic(), t + 1)
            truth.put(m.encode(m.Truth(header, positions(t), np.zeros((n, 2)))))

        runner = threading.Thread(target=coordinator.run, args=(3, 1.0), daemon=True)
        runner.start()
        try:
            publish(0)
            assert _wait(lambda: len(got) == n)
            publish(1)
            assert _wait(lambda: len(got) == 2 * n)
            publish(0)  # older than the last published: no pose from it
            publish(2)  # the last tick: the loop ends with it
            runner.join(timeout=3.0)
            assert not runner.is_alive()
            assert _wait(lambda: len(got) == 3 * n)
            time.sleep(0.1)  # nothing more comes
        finally:
            coordinator.stop.set()
            runner.join(timeout=3.0)
            coordinator.close()
            sub.undeclare()
    for robot in range(n):
        mine = [(t, pos) for r, t, pos in got if r == robot]
        assert [t for t, _ in mine] == [0, 1, 2]
        assert [pos for _, pos in mine] == [positions(t)[robot].tolist() for t in (0, 1, 2)]
