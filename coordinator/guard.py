"""The guard: stops a robot whose agent is gone.

A Turtlebot3 has no command timeout: while its host node runs, it drives on with the last
cmd_vel it got, so an agent that dies (SIGKILL, a crash, a lost onboard computer) would leave
its robot driving. The guard watches every agent's liveliness token (`alive/<id>`; Zenoh
withdraws it when the agent's session ends, however it ends) and, when one goes, publishes
zero commands on that robot's cmd_vel, STOP_REPEATS of them STOP_EVERY_S apart, so that one
lost sample does not leave it moving. A robot whose agent comes back is the agent's again.

It runs beside the coordinator (the launcher starts it in the coordinator's process for a
ROS 2 swarm) or on its own (`zenswarm guard`), e.g. on each robot's computer for its robot.
Its commands are stamped on the run's clock: the newest mocap tick's time in lockstep (the
simulated clock, as the agents stamp theirs), the wall clock in realtime.
"""

from __future__ import annotations

import threading
import time

import zenoh

from agent import messages as msg
from agent import ros2
from agent.inbox import peek_tick
from agent.keys import Keys

STOP_REPEATS = 10
STOP_EVERY_S = 0.05


class Guard:
    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        config: ros2.Ros2Config,
        robots: list[int],
        dt_s: float,
        sim_time: bool,
        signer: msg.Signer | None = None,
    ):
        self.keys, self.robots, self.dt_s, self.sim_time = keys, set(robots), dt_s, sim_time
        self.signer = signer
        cmd = ros2.CmdVel(config)
        self.pubs = {
            r: ros2.CmdVelPublisher(session, config, r, cmd, node_name="zenswarm_guard_{id}")
            for r in robots
        }
        self.lock = threading.Lock()
        self.newest_tick = -1
        self.alive: set[int] = set()
        self.pending: dict[int, int] = {}  # robot -> stop commands still to send
        self.stopped: list[tuple[int, float]] = []  # (robot, monotonic time its stops began)
        self.stop = threading.Event()
        self.tokens = session.liveliness().declare_subscriber(
            keys.all_robots("alive"), self._on_token, history=True
        )
        self.mocap = (
            session.declare_subscriber(keys.all_robots("mocap"), self._on_mocap)
            if sim_time
            else None
        )
        self.thread = threading.Thread(target=self._loop, name="guard", daemon=True)
        self.thread.start()

    def _on_token(self, sample: zenoh.Sample) -> None:
        robot = self.keys.robot_id(str(sample.key_expr), "alive")
        if robot is None or robot not in self.robots:
            return
        with self.lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(robot)
                self.pending.pop(robot, None)  # its agent is back: its commands stand
            elif robot in self.alive:
                self.alive.discard(robot)
                self.pending[robot] = STOP_REPEATS
                self.stopped.append((robot, time.monotonic()))

    def _on_mocap(self, sample: zenoh.Sample) -> None:
        body = msg.open_sealed(bytes(sample.payload.to_bytes()), self.signer)
        tick = None if body is None else peek_tick(body)
        if tick is not None and tick > self.newest_tick:
            self.newest_tick = tick

    def _stamp_ns(self) -> int:
        if self.sim_time:  # the round after the newest pose: the first the agent did not answer
            return round((self.newest_tick + 1) * self.dt_s * 1e9)
        return time.time_ns()

    def _loop(self) -> None:
        while not self.stop.wait(STOP_EVERY_S):
            with self.lock:
                due = [r for r, left in self.pending.items() if left > 0]
                for r in due:
                    self.pending[r] -= 1
            for r in due:
                self.pubs[r].publish(0.0, 0.0, self._stamp_ns())

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=2.0)
        self.tokens.undeclare()
        if self.mocap is not None:
            self.mocap.undeclare()
        for pub in self.pubs.values():
            pub.undeclare()
