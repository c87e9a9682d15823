"""A vehicle emulator: quadrotors whose autopilots speak MAVLink 2 as a PX4 or an ArduPilot Copter
does for offboard control from a companion computer, flying the Crazyflie model (sim.cf2x).

One `Fleet` serves N vehicles, each on its own pymavlink endpoint (system id = robot id + 1,
component 1). What each autopilot does here:

- HEARTBEAT at 1 Hz: MAV_TYPE_QUADROTOR, the autopilot's id, base_mode with CUSTOM_MODE_ENABLED
  (and SAFETY_ARMED when armed), custom_mode in the autopilot's own numbering (agent.mavlink),
  system_status STANDBY or ACTIVE.
- COMMAND_LONG → COMMAND_ACK with the command's id and a result by the autopilot's rules:
  PX4 takes OFFBOARD only after setpoints have streamed for more than 1 s (else
  TEMPORARILY_REJECTED) and arms only with a fused vision estimate (VISION_POSITION_ESTIMATE or
  ODOMETRY within the last 0.5 s; else DENIED); ArduPilot enters GUIDED only with an EKF
  origin (else FAILED: without GPS it has no position), arms in GUIDED and takes off with
  MAV_CMD_NAV_TAKEOFF. Unknown commands: UNSUPPORTED.
- SET_GPS_GLOBAL_ORIGIN: the first sets the EKF origin (later ones change nothing, as on both
  autopilots); each is answered with GPS_GLOBAL_ORIGIN. A hovering vehicle has one already.
- SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED, honouring its type mask: velocity only,
  or position (+ velocity); the DSL PID tracks it.
- The offboard-loss failsafe: PX4 switches to HOLD (or LAND, `failsafe`) when no setpoint came
  for COM_OF_LOSS_T = 1 s; ArduPilot brakes after GUID_TIMEOUT = 3 s without a velocity
  setpoint (a position target does not time out).
- LOCAL_POSITION_NED and ATTITUDE at `telemetry_hz`, or at the rate MAV_CMD_SET_MESSAGE_INTERVAL
  asks for on a vehicle's link (µs, −1 off, 0 the default); EXTENDED_SYS_STATE (on the ground /
  in the air) at 1 Hz.

With a signing key every frame sent is signed and a frame without a good signature is refused
and counted (agent.mavlink.Refusals), before anything in it is read.
"""

from __future__ import annotations

import math
import select
import socket
import struct
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from agent import mavlink as ml
from agent.errors import ConfigError
from sim import cf2x

mav = ml.mav
mavutil = ml.mavutil
OFFBOARD_STREAM_S = 1.0  # PX4: setpoints must have streamed this long before OFFBOARD
COM_OF_LOSS_T_S = 1.0  # PX4's offboard-loss timeout (default)
GUID_TIMEOUT_S = 3.0  # ArduPilot Copter's guided-command timeout (default)
VISION_FRESH_S = 0.5  # PX4: a vision estimate this recent counts as fused
LAND_SPEED_MPS = 0.5
STREAMS = ml.TELEMETRY  # the streams with a rate: LOCAL_POSITION_NED, ATTITUDE
ON_GROUND_M = 0.02
STATUS_S = 2.0  # `zenswarm vehicle`'s status line period [s]
SO_TIMESTAMPNS = 35  # Linux (asm-generic): stamp each datagram with the kernel's receive time


class StampedSocket:
    """A UDP socket whose recvfrom keeps when the kernel received the datagram it returns
    (`stamp`, on time.monotonic's clock; the time of the read where the kernel gives none):
    when a message reached the vehicle, apart from how long one emulator serving many
    autopilots took to come round to reading it. Everything else is the socket's own."""

    def __init__(self, sock: socket.socket):
        self._sock = sock
        self.stamp: float | None = None
        self.kernel = False
        if sys.platform == "linux":
            try:
                sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
                self.kernel = True
            except OSError:
                pass

    def recvfrom(self, size: int):
        data, ancillary, _, addr = self._sock.recvmsg(size, 64)
        mono, real = time.monotonic(), time.time()
        self.stamp = mono
        for level, kind, raw in ancillary:
            if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(raw) >= 16:
                sec, nsec = struct.unpack("qq", raw[:16])  # struct timespec, CLOCK_REALTIME
                self.stamp = mono - (real - (sec + nsec * 1e-9))
        return data, addr

    def __getattr__(self, name: str):
        return getattr(self._sock, name)


@dataclass
class Autopilot:
    """One vehicle's autopilot state."""

    robot_id: int
    kind: str  # "px4" | "ardupilot"
    mode: str
    armed: bool = False
    streaming_since: float | None = None  # first setpoint of the current stream
    last_setpoint: float | None = None
    last_vision: float | None = None
    vision_count: int = 0
    vision_pose: tuple | None = None  # the last one's (x, y, z [m] NED, yaw [rad] NED)
    setpoint_mask: int = ml.TYPE_MASK["full"]
    refused: ml.Refusals = field(default_factory=ml.Refusals)
    not_finite: int = 0  # setpoints refused for a NaN or infinite field
    lead_m_max: float = 0.0  # the farthest a position setpoint was from the vehicle [m]
    failsafes: list = field(default_factory=list)  # (time, from mode, to mode)
    origin: tuple | None = None  # the EKF origin (latitude, longitude [degE7], altitude [mm])
    commands: list = field(default_factory=list)  # (command name, result name)

    @property
    def system(self) -> int:
        return self.robot_id + 1


class Autopilots:
    """The autopilots of N vehicles on their MAVLink endpoints: messages, modes, arming,
    failsafes and telemetry, and the setpoint each one tracks now (`target_pos`,
    `target_vel`, (N, 3) world frame). What flies the vehicles is the owner's: `Fleet` here, the
    sim server's model in a simulated run (sim.mavlink_vehicles). `bodies()` gives the
    vehicles' state (pos, vel (N, 3), rot (N, 3, 3)); `on_setpoint(i, time_boot_ms, arrived)` is
    told of each setpoint a flying vehicle took, with when its datagram reached the vehicle's
    socket (monotonic clock, StampedSocket).

    `hovering`: the vehicles start in the air, armed in position hold (POSCTL / LOITER), as a
    pilot hands a hovering swarm to its companion computers; else on the ground, disarmed."""

    def __init__(
        self,
        urls: list[str],
        kind: str,
        bodies,
        key: bytes | None = None,
        failsafe: str = "hold",
        telemetry_hz: float = 30.0,
        hovering: bool = False,
        on_setpoint=None,
        robot_ids: list[int] | None = None,
    ):
        if kind not in ml.AUTOPILOTS:
            raise ValueError(f"kind must be one of {ml.AUTOPILOTS}, got {kind!r}")
        self.kind, self.failsafe, self.bodies = kind, failsafe, bodies
        self.on_setpoint = on_setpoint
        ids = list(range(len(urls))) if robot_ids is None else list(robot_ids)
        self.conns = [
            ml.connect(u, r + 1, ml.AUTOPILOT_COMPONENT, key, inbound=True)
            for r, u in zip(ids, urls, strict=True)
        ]
        for c in self.conns:
            if isinstance(c, mavutil.mavudp):
                c.port = StampedSocket(c.port)
        # the links serve() waits on, by file descriptor, and those it reads every time
        self._socketed = {
            c.port.fileno(): i for i, c in enumerate(self.conns) if hasattr(c, "port")
        }
        self._fds = list(self._socketed)
        self._unsocketed = [i for i, c in enumerate(self.conns) if not hasattr(c, "port")]
        self.arrived = 0.0  # when the message being handled reached its socket
        first = "POSCTL" if kind == "px4" else ("LOITER" if hovering else "STABILIZE")
        # A hovering vehicle holds a position, so its EKF has an origin (here 0°, 0°, 0 m).
        self.autopilots = [
            Autopilot(r, kind, first, armed=hovering, origin=(0, 0, 0) if hovering else None)
            for r in ids
        ]
        pos = bodies()[0]
        self.target_pos, self.target_vel = np.array(pos, dtype=float), np.zeros((len(urls), 3))
        self.telemetry_dt = 1.0 / telemetry_hz
        # each vehicle's period [s] of each of STREAMS, and when it is next due
        self.stream_dt = np.full((len(urls), len(STREAMS)), self.telemetry_dt)
        self._stream_due = np.zeros((len(urls), len(STREAMS)))
        self.started = time.monotonic()
        self._next_heartbeat = 0.0

    def now(self) -> float:
        return time.monotonic() - self.started

    def flying(self, i: int) -> bool:
        """Whether vehicle i flies its agent's setpoints (armed, in OFFBOARD / GUIDED)."""
        ap = self.autopilots[i]
        return ap.armed and ap.mode == ml.FLY_MODE[ap.kind]

    # -- messages ---------------------------------------------------------------------------
    def serve(self, wait_s: float) -> None:
        """Handle every message that has arrived, waiting up to wait_s for the first. Only the
        links with a datagram waiting are read (each until it is empty, so that no message
        stays in pymavlink's buffer), and those without a socket to wait on every time."""
        ready = self._unsocketed
        if self._socketed:
            waiting = select.select(self._fds, [], [], max(0.0, wait_s))[0]
            ready = sorted([self._socketed[fd] for fd in waiting] + self._unsocketed)
        for i in ready:
            conn = self.conns[i]
            for _ in range(1000):  # bounded: a flood cannot hold the loop
                msg = conn.recv_msg()
                if msg is None:
                    break
                self.arrived = getattr(conn.port, "stamp", None) or time.monotonic()
                self._handle(i, msg)

    def _handle(self, i: int, msg) -> None:
        ap = self.autopilots[i]
        if ap.refused.count(msg):
            return
        kind = msg.get_type()
        if kind in ("VISION_POSITION_ESTIMATE", "ODOMETRY"):
            ap.last_vision, ap.vision_count = self.now(), ap.vision_count + 1
            ap.vision_pose = (msg.x, msg.y, msg.z, _vision_yaw(msg))
            return
        if getattr(msg, "target_system", None) != ap.system:
            return  # BAD_DATA, heartbeats and what another vehicle is told
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._setpoint(i, msg)
        elif kind == "SET_GPS_GLOBAL_ORIGIN":
            if ap.origin is None:
                ap.origin = (msg.latitude, msg.longitude, msg.altitude)
            self.conns[i].mav.gps_global_origin_send(*ap.origin, int(time.time() * 1e6))
        elif kind == "COMMAND_LONG":
            result = self._command(i, msg)
            ap.commands.append((_name("MAV_CMD", msg.command), _name("MAV_RESULT", result)))
            self.conns[i].mav.command_ack_send(
                msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )

    def _setpoint(self, i: int, msg) -> None:
        ap, t = self.autopilots[i], self.now()
        if ap.last_setpoint is None or t - ap.last_setpoint > 0.5:  # a new stream (> 2 Hz)
            ap.streaming_since = t
        ap.last_setpoint, ap.setpoint_mask = t, msg.type_mask
        if msg.coordinate_frame != mav.MAV_FRAME_LOCAL_NED or not self.flying(i):
            return
        pos_given = not msg.type_mask & 0x7
        vel_given = not msg.type_mask & 0x38
        given = [msg.x, msg.y, msg.z] * pos_given + [msg.vx, msg.vy, msg.vz] * vel_given
        if not all(map(math.isfinite, given)):  # refused, counted: a setpoint must be a place
            ap.not_finite += 1
            return
        if pos_given:
            self.target_pos[i] = ml.from_ned(np.array([msg.x, msg.y, msg.z]))
            lead = float(np.linalg.norm(self.target_pos[i] - self.bodies()[0][i]))
            ap.lead_m_max = max(ap.lead_m_max, lead)
        if vel_given:
            self.target_vel[i] = ml.from_ned(np.array([msg.vx, msg.vy, msg.vz]))
        else:
            self.target_vel[i] = 0.0
        if vel_given and not pos_given:  # velocity control: no position error
            self.target_pos[i] = self.bodies()[0][i]
        if self.on_setpoint is not None:
            self.on_setpoint(i, msg.time_boot_ms, self.arrived)

    def _command(self, i: int, msg) -> int:
        ap, t = self.autopilots[i], self.now()
        if msg.command == mav.MAV_CMD_DO_SET_MODE:
            wanted = next(
                (
                    n
                    for n, p in ml.MODES[ap.kind].items()
                    if tuple(int(x) for x in (msg.param2, msg.param3)[: len(p)]) == p
                ),
                None,
            )
            if wanted is None:
                return mav.MAV_RESULT_UNSUPPORTED
            if ap.kind == "ardupilot" and wanted == "GUIDED" and ap.origin is None:
                return mav.MAV_RESULT_FAILED  # no position without GPS or an EKF origin
            if ap.kind == "px4" and wanted == "OFFBOARD":
                streamed = ap.streaming_since is not None and t - ap.last_setpoint < 0.5
                if not streamed or t - ap.streaming_since < OFFBOARD_STREAM_S:
                    return mav.MAV_RESULT_TEMPORARILY_REJECTED
            self._enter(i, wanted)
            return mav.MAV_RESULT_ACCEPTED
        if msg.command == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 == 0:
                ap.armed = False
                return mav.MAV_RESULT_ACCEPTED
            if ap.armed:  # already: nothing to check
                return mav.MAV_RESULT_ACCEPTED
            if ap.kind == "px4" and (ap.last_vision is None or t - ap.last_vision > VISION_FRESH_S):
                return mav.MAV_RESULT_DENIED  # no position estimate
            if ap.kind == "ardupilot" and ap.mode != "GUIDED":
                return mav.MAV_RESULT_DENIED
            self.target_pos[i], self.target_vel[i] = self.bodies()[0][i], 0.0  # hold there
            ap.armed = True
            return mav.MAV_RESULT_ACCEPTED
        if msg.command == mav.MAV_CMD_NAV_TAKEOFF:
            if ap.kind != "ardupilot" or not ap.armed or ap.mode != "GUIDED":
                return mav.MAV_RESULT_DENIED
            self.target_pos[i] = [*self.bodies()[0][i, :2], msg.param7]
            ap.last_setpoint = t  # the take-off is a position target: no guided timeout
            ap.setpoint_mask = ml.TYPE_MASK["full"]
            return mav.MAV_RESULT_ACCEPTED
        if msg.command == mav.MAV_CMD_NAV_LAND:
            self._enter(i, "LAND")
            return mav.MAV_RESULT_ACCEPTED
        if msg.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(i, int(msg.param1), msg.param2)
        return mav.MAV_RESULT_UNSUPPORTED

    def _set_interval(self, i: int, msg_id: int, interval_us: float) -> int:
        """A stream's period on vehicle i's link, as PX4 and ArduPilot take it: µs, −1 off, 0
        the default. Only position and attitude are streamed at a rate here; the others are
        acknowledged and keep theirs."""
        if not (math.isfinite(interval_us) and interval_us >= -1):
            return mav.MAV_RESULT_DENIED
        if msg_id in STREAMS:
            dt = {-1: math.inf, 0: self.telemetry_dt}.get(interval_us, interval_us * 1e-6)
            self.stream_dt[i, STREAMS.index(msg_id)] = dt
        return mav.MAV_RESULT_ACCEPTED

    def _enter(self, i: int, mode: str) -> None:
        """Mode change; holding and landing start from where the vehicle is."""
        self.autopilots[i].mode = mode
        if mode in ("HOLD", "BRAKE", "LOITER", "LAND"):
            self.target_pos[i], self.target_vel[i] = self.bodies()[0][i], 0.0

    def timeouts(self) -> None:
        """The failsafes and the landings, at the autopilots' own clock."""
        t, pos = self.now(), self.bodies()[0]
        for i, ap in enumerate(self.autopilots):
            if ap.mode == "LAND" and ap.armed:  # descend, then disarm on the ground
                self.target_vel[i] = [0.0, 0.0, -LAND_SPEED_MPS]
                self.target_pos[i, 2] = max(0.0, pos[i, 2] - LAND_SPEED_MPS * 0.2)
                if pos[i, 2] < ON_GROUND_M:
                    ap.armed = False
            if not self.flying(i) or ap.last_setpoint is None:
                continue
            quiet = t - ap.last_setpoint
            if ap.kind == "px4" and quiet > COM_OF_LOSS_T_S:
                to = "LAND" if self.failsafe == "land" else "HOLD"
            elif ap.kind == "ardupilot" and quiet > GUID_TIMEOUT_S and ap.setpoint_mask & 0x7:
                to = "BRAKE"  # a velocity or acceleration command went stale
            else:
                continue
            ap.failsafes.append((t, ap.mode, to))
            self._enter(i, to)

    def telemetry(self) -> None:
        """HEARTBEAT and EXTENDED_SYS_STATE at 1 Hz, position and attitude at each vehicle's
        rate of them (telemetry_hz unless its companion asked for another)."""
        t = self.now()
        stamp = int(t * 1000) & 0xFFFFFFFF
        if t >= self._next_heartbeat:
            self._next_heartbeat = t + 1.0
            for i, (ap, conn) in enumerate(zip(self.autopilots, self.conns, strict=True)):
                base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                base |= mav.MAV_MODE_FLAG_SAFETY_ARMED if ap.armed else 0
                status = mav.MAV_STATE_ACTIVE if ap.armed else mav.MAV_STATE_STANDBY
                conn.mav.heartbeat_send(
                    mav.MAV_TYPE_QUADROTOR,
                    ml.AUTOPILOT_IDS[ap.kind],
                    base,
                    ml.custom_mode(ap.kind, ap.mode),
                    status,
                )
                landed = self.bodies()[0][i, 2] < ON_GROUND_M
                conn.mav.extended_sys_state_send(
                    0, mav.MAV_LANDED_STATE_ON_GROUND if landed else mav.MAV_LANDED_STATE_IN_AIR
                )
        due = t >= self._stream_due
        if due.any():
            self._stream_due[due] = t + self.stream_dt[due]
            body_pos, body_vel, rot = self.bodies()
            pos, vel, rpy = ml.to_ned(body_pos), ml.to_ned(body_vel), cf2x.euler(rot)
            for i, conn in enumerate(self.conns):
                if due[i, 0]:
                    p, v = map(float, pos[i]), map(float, vel[i])
                    conn.mav.local_position_ned_send(stamp, *p, *v)
                if due[i, 1]:
                    roll, pitch, yaw = (float(a) for a in rpy[i])
                    conn.mav.attitude_send(stamp, roll, -pitch, ml.yaw_to_ned(yaw), 0.0, 0.0, 0.0)

    def status(self) -> dict:
        """How many are armed, how many in each mode, what was refused."""
        modes: dict[str, int] = {}
        for ap in self.autopilots:
            modes[ap.mode] = modes.get(ap.mode, 0) + 1
        return {
            "armed": sum(ap.armed for ap in self.autopilots),
            "modes": modes,
            "refused": {
                "unsigned": sum(ap.refused.unsigned for ap in self.autopilots),
                "bad_signature": sum(ap.refused.bad_signature for ap in self.autopilots),
            },
        }

    def close(self) -> None:
        for conn in self.conns:
            conn.close()


class Fleet(Autopilots):
    """Emulated vehicles flown here, in real time: the Crazyflie model under its PID tracking
    each autopilot's setpoint (a disarmed one stands with its rotors still). `start` (N, 3):
    where they stand (on the ground below it) or, `hovering`, hover."""

    def __init__(
        self,
        urls: list[str],
        kind: str = "px4",
        start: np.ndarray | None = None,
        key: bytes | None = None,
        failsafe: str = "hold",
        telemetry_hz: float = 30.0,
        quad: cf2x.Quad | None = None,
        pid_hz: float = 60.0,
        physics_hz: float = 240.0,
        hovering: bool = False,
        robot_ids: list[int] | None = None,
    ):
        n = len(urls)
        self.quad = quad or cf2x.Quad()
        where = np.zeros((n, 3)) if start is None else np.array(start, dtype=float)
        if not hovering:
            where[:, 2] = 0.0
        self.body = cf2x.resting(where, np.zeros(n))
        if hovering:
            self.body.rpm[:] = self.quad.hover_rpm
        self.pid = cf2x.Pid.at(self.body)
        self.pid_dt, self.substeps = 1.0 / pid_hz, round(physics_hz / pid_hz)
        super().__init__(
            urls,
            kind,
            lambda: (self.body.pos, self.body.vel, self.body.rot),
            key,
            failsafe,
            telemetry_hz,
            hovering,
            robot_ids=robot_ids,
        )
        self._last_step = self.started

    def _fly(self) -> None:
        """One PID period of every vehicle; disarmed ones stand with their rotors still."""
        armed = np.array([a.armed for a in self.autopilots])
        target = (self.target_pos, self.target_vel, np.zeros(len(armed)))
        dt_s = self.pid_dt / self.substeps
        cf2x.fly(self.body, self.pid, target, self.quad, self.substeps, self.substeps, dt_s, armed)

    def step(self, until: float) -> None:
        """Serve and fly until the fleet's clock reads `until` [s]."""
        while True:
            t = self.now()
            if t >= until:
                return
            self.serve(min(until - t, self.pid_dt))
            while self._last_step + self.pid_dt <= time.monotonic():
                self._last_step += self.pid_dt
                self._fly()
            self.timeouts()
            self.telemetry()


def serve_swarm(spec, robots: list[int], hovering: bool, stop, seconds: float | None = None):
    """`zenswarm vehicle`: the swarm file's vehicles `robots` emulated here (where each agent's
    connection string points), at their start points on the ground (or hovering), until `stop`
    is set or `seconds` have passed; a status line every STATUS_S. Returns the last status."""
    from sim.dynamics import quadrotor
    from sim.mavlink_vehicles import vehicle_url

    cfg = spec.mavlink_config
    try:
        urls = [vehicle_url(cfg.url_for(r)) for r in robots]
    except ValueError as exc:
        raise ConfigError(f"mavlink.url: {exc}") from None
    params = quadrotor.params(spec.scenario)
    start = quadrotor.start_points(spec.initial_positions()[None], params)[0][robots]
    fleet = Fleet(
        urls, cfg.autopilot, start, cfg.key, cfg.on_stop, hovering=hovering, robot_ids=robots
    )
    status = {}
    try:
        while not stop.is_set() and (seconds is None or fleet.now() < seconds):
            fleet.step(fleet.now() + STATUS_S)
            status = fleet.status()
            print(
                f"vehicle: {status['armed']}/{len(robots)} armed, modes {status['modes']},"
                f" refused {status['refused']}",
                flush=True,
            )
    finally:
        fleet.close()
    return status


def _vision_yaw(msg) -> float:
    """The yaw of a VISION_POSITION_ESTIMATE, or of an ODOMETRY's quaternion (w, x, y, z)."""
    if msg.get_type() == "VISION_POSITION_ESTIMATE":
        return msg.yaw
    w, x, y, z = msg.q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def _name(enum: str, value: int) -> str:
    entry = mav.enums[enum].get(value)
    return entry.name if entry is not None else str(value)
