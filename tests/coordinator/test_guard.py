"""The guard stops a robot whose agent's liveliness token goes, and leaves the others alone."""

import threading

from agent import ros2
from agent.keys import Keys
from agent.transport import ZenohSettings, free_tcp_port, open_session
from coordinator.guard import STOP_REPEATS, Guard


def test_the_guard_sends_zero_commands_to_a_robot_whose_agent_is_gone():
    config = ros2.Ros2Config(distro="jazzy")
    cmd = ros2.CmdVel(config)
    keys = Keys("guardtest")
    port = free_tcp_port()
    got: dict[int, list] = {0: [], 1: []}
    lock, zeros = threading.Lock(), threading.Event()

    def on(robot):
        def on_sample(sample):
            v, w, _ = cmd.decode(bytes(sample.payload.to_bytes()))
            with lock:
                got[robot].append((v, w))
                if len(got[1]) >= STOP_REPEATS:
                    zeros.set()

        return on_sample

    with (
        open_session(ZenohSettings.loopback_router(port)),
        open_session(ZenohSettings.loopback_client(port)) as robots,
        open_session(ZenohSettings.loopback_client(port)) as agents,
        open_session(ZenohSettings.loopback_client(port)) as guard_session,
    ):
        subs = [robots.declare_subscriber(ros2.cmd_vel_key(config, cmd, r), on(r)) for r in (0, 1)]
        tokens = {r: agents.liveliness().declare_token(keys.robot("alive", r)) for r in (0, 1)}
        guard = Guard(guard_session, keys, config, [0, 1], 0.05, sim_time=False)
        try:
            for _ in range(100):  # the guard has seen both agents
                if guard.alive == {0, 1}:
                    break
                threading.Event().wait(0.05)
            assert guard.alive == {0, 1}
            tokens.pop(1).undeclare()  # agent 1 is gone
            assert zeros.wait(5.0)
        finally:
            guard.close()
            for t in tokens.values():
                t.undeclare()
            for s in subs:
                s.undeclare()
    assert got[1][:STOP_REPEATS] == [(0.0, 0.0)] * STOP_REPEATS
    assert got[0] == []  # a robot whose agent lives is the agent's
    assert [r for r, _ in guard.stopped] == [1]
