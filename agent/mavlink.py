"""MAVLink 2 to a vehicle's autopilot (PX4 or ArduPilot Copter), spoken with pymavlink: what a
companion computer sends and what both ends agree on (robot.backend "mavlink").

The agent is the vehicle's companion computer: the vehicle's system id (robot id + 1),
component 191 (MAV_COMP_ID_ONBOARD_COMPUTER). It waits for the autopilot's HEARTBEAT, then
engages it the way each autopilot asks (`Autopilot.engage`): PX4 streams setpoints for more
than a second, switches to OFFBOARD and arms; ArduPilot switches to GUIDED, arms and takes off.
Every COMMAND_LONG waits for its COMMAND_ACK; a refusal is one line (AutopilotError) and the
vehicle is not flown. Then SET_POSITION_TARGET_LOCAL_NED every control period (`setpoint`:
velocity only, or position + velocity + acceleration) and the motion-capture pose as
VISION_POSITION_ESTIMATE or ODOMETRY (`vision`, `vision_message`). A vehicle without GPS needs
the EKF origin, the place its local frame hangs from, before it can hold a position: with
`origin` set the agent sends it (SET_GPS_GLOBAL_ORIGIN) and waits for the vehicle's
GPS_GLOBAL_ORIGIN before it engages. On stop the vehicle holds or lands (`on_stop`).

Frames: the mocap world is z up (x, y, z = east, north, up); MAVLink's local frame is NED.
`to_ned` maps it once for positions, velocities and accelerations: (x, y, z)_NED = (y, x, −z),
yaw_NED = π/2 − yaw.

Signing: with a swarm key (32 bytes, `signing_key_file`) every frame sent is signed and every
frame received must carry a good signature; the others come back from pymavlink as BAD_DATA
"Invalid signature" and are refused and counted (`Refusals`), unsigned apart from wrongly
signed. pymavlink's allow_unsigned_callback is never set: it would also admit wrong keys.
"""

from __future__ import annotations

import hashlib
import math
import os
import re
import sys
import time
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from agent.errors import AutopilotError, ConfigError

# MAVLink 2 must be chosen before pymavlink's mavutil is first imported anywhere in the process.
os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

mav = mavutil.mavlink
if mav.WIRE_PROTOCOL_VERSION != "2.0":  # imported in MAVLink 1 mode before this module
    raise ImportError("pymavlink was imported without MAVLINK20=1: MAVLink 2 is needed")

AUTOPILOTS = ("px4", "ardupilot")
SETPOINTS = ("velocity", "full")  # full: position + velocity + acceleration
ON_STOP = ("hold", "land")
VISION_MESSAGES = ("vision_position_estimate", "odometry")
COMPANION_COMPONENT = mav.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
AUTOPILOT_COMPONENT = mav.MAV_COMP_ID_AUTOPILOT1  # 1
AUTOPILOT_IDS = {"px4": mav.MAV_AUTOPILOT_PX4, "ardupilot": mav.MAV_AUTOPILOT_ARDUPILOTMEGA}
# The autopilot's streams the agent sets the rate of (telemetry_hz): it needs neither.
TELEMETRY = (mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mav.MAVLINK_MSG_ID_ATTITUDE)
# SET_POSITION_TARGET_LOCAL_NED type masks (1 = ignore); yaw and yaw rate ignored throughout.
TYPE_MASK = {"velocity": 0x0DC7, "full": 0x0C00}  # 3527; 3072 = position + velocity + acceleration


# The modes each autopilot uses here, as MAV_CMD_DO_SET_MODE's custom mode parameters: PX4's
# (main mode, sub mode), ArduPilot Copter's mode number.
MODES = {
    "px4": {"POSCTL": (3, 0), "OFFBOARD": (6, 0), "HOLD": (4, 3), "LAND": (4, 6)},
    "ardupilot": {"STABILIZE": (0,), "GUIDED": (4,), "LOITER": (5,), "LAND": (9,), "BRAKE": (17,)},
}


def custom_mode(autopilot: str, name: str) -> int:
    """The HEARTBEAT custom_mode of a mode (PX4: main << 16 | sub << 24)."""
    params = MODES[autopilot][name]
    return params[0] << 16 | params[1] << 24 if autopilot == "px4" else params[0]


def mode_name(autopilot: str, value: int) -> str:
    """The name of a HEARTBEAT custom_mode (its number where it is none of MODES)."""
    names = {custom_mode(autopilot, n): n for n in MODES[autopilot]}
    return names.get(value, str(value))


FLY_MODE = {"px4": "OFFBOARD", "ardupilot": "GUIDED"}
STOP_MODE = {
    ("px4", "hold"): "HOLD",
    ("px4", "land"): "LAND",
    ("ardupilot", "hold"): "BRAKE",
    ("ardupilot", "land"): "LAND",
}


@dataclass(frozen=True)
class MavlinkConfig:
    """The swarm file's [mavlink] table."""

    # pymavlink connection string, a template: {id} the robot id, {N+id} N plus it
    url: str = "udpout:127.0.0.1:{14540+id}"
    autopilot: str = "px4"
    setpoint: str = "full"
    signing_key_file: str | None = None
    on_stop: str = "hold"
    vision_hz: float = 30.0  # how often the mocap pose goes to the autopilot
    vision_message: str = "vision_position_estimate"  # or "odometry"
    origin: tuple | None = None  # the EKF origin [latitude °, longitude °, altitude m]
    takeoff_m: float = 1.0  # ArduPilot: the take-off altitude before the setpoints start
    # The rate [Hz] the agent asks its autopilot to stream position and attitude at on its link
    # (it reads neither: its pose is the mocap's); 0 leaves the autopilot's own rates.
    telemetry_hz: float = 2.0
    timeout_s: float = 10.0  # for the autopilot's heartbeat and for each COMMAND_ACK
    key: bytes | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name, choices in (
            ("autopilot", AUTOPILOTS),
            ("setpoint", SETPOINTS),
            ("on_stop", ON_STOP),
            ("vision_message", VISION_MESSAGES),
        ):
            if getattr(self, name) not in choices:
                raise ConfigError(
                    f"mavlink.{name}: {getattr(self, name)!r} (choose from {', '.join(choices)})"
                )
        # each number must exceed 0, or with zero_ok be at least 0
        for name, zero_ok in (
            ("vision_hz", False),
            ("takeoff_m", False),
            ("timeout_s", False),
            ("telemetry_hz", True),  # 0: the autopilot's own rates
        ):
            value = getattr(self, name)
            number = isinstance(value, int | float) and math.isfinite(value)
            if not (number and (value >= 0 if zero_ok else value > 0)):
                bound = ">= 0" if zero_ok else "> 0"
                raise ConfigError(f"mavlink.{name}: {value!r} must be a number {bound}")
        self.url_for(0)  # the template's own check
        if self.origin is not None:
            object.__setattr__(self, "origin", check_origin(self.origin))
        if self.signing_key_file is not None and self.key is None:
            object.__setattr__(self, "key", read_key(Path(self.signing_key_file)))

    @classmethod
    def from_table(cls, table: dict) -> MavlinkConfig:
        names = [f.name for f in fields(cls) if f.name != "key"]
        for key in table:
            if key not in names:
                raise ConfigError(f"mavlink.{key}: not a MAVLink setting (choose from {names})")
        return cls(**table)

    def url_for(self, robot_id: int) -> str:
        """The connection string of this robot's autopilot."""

        def value(m: re.Match) -> str:
            return str(robot_id + int(m.group(1) or 0))

        url = re.sub(r"\{(?:(\d+)\s*\+\s*)?id\}", value, self.url)
        if "{" in url or "}" in url:
            raise ConfigError(
                f"mavlink.url: {self.url!r}: only {{id}} and {{N+id}} can be filled in"
            )
        kind = url.split(":", 1)[0]
        if kind not in ("udpin", "udpout", "udp", "tcp", "tcpin") and not url.startswith("/dev/"):
            raise ConfigError(
                f"mavlink.url: {self.url!r} is not a pymavlink connection string"
                " (udpin:, udpout:, tcp:, tcpin: HOST:PORT, or a serial device /dev/...)"
            )
        return url


def check_origin(origin) -> tuple[float, float, float]:
    """[latitude °, longitude °, altitude m], each finite, latitude within ±90° and longitude
    within ±180°."""
    ok = (
        isinstance(origin, list | tuple)
        and len(origin) == 3
        and all(isinstance(x, int | float) and not isinstance(x, bool) for x in origin)
        and all(math.isfinite(x) for x in origin)
    )
    if not ok or abs(origin[0]) > 90 or abs(origin[1]) > 180:
        raise ConfigError(
            f"mavlink.origin: {origin!r} must be [latitude °, longitude °, altitude m]"
            " (|latitude| ≤ 90, |longitude| ≤ 180)"
        )
    return (float(origin[0]), float(origin[1]), float(origin[2]))


def origin_fields(origin: tuple[float, float, float]) -> tuple[int, int, int]:
    """SET_GPS_GLOBAL_ORIGIN's integers: latitude and longitude [degE7], altitude [mm]."""
    return round(origin[0] * 1e7), round(origin[1] * 1e7), round(origin[2] * 1e3)


def read_key(path: Path) -> bytes:
    """A MAVLink 2 signing key: a file of 32 bytes, or of 64 hex digits."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"mavlink.signing_key_file: {str(path)!r}: {exc.strerror}") from None
    text = raw.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(raw) == 32:
        return raw
    raise ConfigError(
        f"mavlink.signing_key_file: {str(path)!r} holds {len(raw)} bytes; a key is 32 bytes"
        " (or 64 hex digits)"
    )


def to_ned(v: np.ndarray) -> np.ndarray:
    """World (x east, y north, z up) vectors (..., 3) in NED."""
    v = np.asarray(v, dtype=float)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def from_ned(v: np.ndarray) -> np.ndarray:
    """NED vectors (..., 3) in the world frame (the map is its own inverse)."""
    return to_ned(v)


def yaw_to_ned(yaw: float) -> float:
    return math.remainder(math.pi / 2 - yaw, 2 * math.pi)


@dataclass
class Refusals:
    """Frames a signing end refused: unsigned, and signed with another key."""

    unsigned: int = 0
    bad_signature: int = 0

    def count(self, msg) -> bool:
        """Count msg if it is a refused frame; True if it was."""
        if msg.get_type() != "BAD_DATA" or "signature" not in str(getattr(msg, "reason", "")):
            return False
        data = bytes(msg.data)
        if len(data) > 2 and data[2] & mav.MAVLINK_IFLAG_SIGNED:
            self.bad_signature += 1
        else:
            self.unsigned += 1
        return True

    def as_dict(self) -> dict:
        return {"unsigned": self.unsigned, "bad_signature": self.bad_signature}


def connect(url: str, system: int, component: int, key: bytes | None, inbound: bool = False):
    """A pymavlink connection at url as (system, component), signing with key if given."""
    try:
        conn = mavutil.mavlink_connection(
            url, source_system=system, source_component=component, autoreconnect=False
        )
    except OSError as exc:
        raise AutopilotError(f"mavlink: cannot open {url!r}: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise ConfigError(f"mavlink.url: {url!r}: {exc}") from None
    if key is not None:
        conn.setup_signing(key, sign_outgoing=True, link_id=0 if inbound else 1)
        conn.mav.check_signature = _signature_first(conn.mav, key)
    return conn


def _signature_first(link, key: bytes):
    """pymavlink's check of an incoming signature, with the signature checked first.

    pymavlink records a frame's timestamp as its stream's newest before it checks the frame's
    signature, so a frame signed with a wrong key and a later timestamp made the key holder's
    next frames "old" and refused (a sender without the key could silence one with it). Here
    a frame whose signature is wrong is refused before it is looked at; one whose signature
    is right goes through pymavlink's own check (its timestamp rules)."""
    own = link.check_signature

    def check(msgbuf, src_system: int, src_component: int) -> bool:
        if hashlib.sha256(key + bytes(msgbuf[:-6])).digest()[:6] != bytes(msgbuf[-6:]):
            return False
        return own(msgbuf, src_system, src_component)

    return check


class Autopilot:
    """The companion computer's link to one vehicle's autopilot."""

    def __init__(self, config: MavlinkConfig, robot_id: int):
        self.config, self.robot_id = config, robot_id
        self.system = robot_id + 1
        self.conn = connect(config.url_for(robot_id), self.system, COMPANION_COMPONENT, config.key)
        self.refused = Refusals()
        self.started = time.monotonic()
        self.mode: str | None = None
        self.armed = False
        self.landed: bool | None = None  # EXTENDED_SYS_STATE's, once heard

    # -- receiving --------------------------------------------------------------------------
    def _recv(self, until: float, want: set[str]):
        """The next message of a type in `want` before the monotonic time `until`, or None
        (what has arrived is read even when `until` has passed); on the way, refused frames
        are counted and heartbeats update mode and armed."""
        while True:
            msg = self.conn.recv_msg()
            if msg is None:
                left = until - time.monotonic()
                if left <= 0:
                    return None
                self.conn.select(min(left, 0.05))
                continue
            if self.refused.count(msg):
                continue
            if msg.get_srcSystem() != self.system:
                continue
            kind = msg.get_type()
            if kind == "HEARTBEAT" and msg.get_srcComponent() == AUTOPILOT_COMPONENT:
                self._heard(msg)
            elif kind == "EXTENDED_SYS_STATE":
                self.landed = msg.landed_state == mav.MAV_LANDED_STATE_ON_GROUND
            if kind in want:
                return msg

    def _heard(self, hb) -> None:
        self.mode = mode_name(self.config.autopilot, hb.custom_mode)
        self.armed = bool(hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)

    def drain(self) -> None:
        """Read whatever has arrived (heartbeats, refused frames) without waiting."""
        self._recv(time.monotonic(), set())

    def _say_here(self) -> None:
        """Our HEARTBEAT: a udpin peer learns our address only from what we send."""
        self.conn.mav.heartbeat_send(
            mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0
        )

    def wait_heartbeat(self) -> None:
        """The autopilot's first HEARTBEAT, of the configured autopilot, within timeout_s."""
        self._say_here()
        until = time.monotonic() + self.config.timeout_s
        while True:
            hb = self._recv(min(until, time.monotonic() + 1.0), {"HEARTBEAT"})
            if hb is not None and hb.get_srcComponent() == AUTOPILOT_COMPONENT:
                break
            if time.monotonic() >= until:
                raise AutopilotError(
                    f"mavlink: no heartbeat from robot {self.robot_id}'s autopilot at"
                    f" {self.config.url_for(self.robot_id)!r} within {self.config.timeout_s:g} s"
                )
            self._say_here()
        want = AUTOPILOT_IDS[self.config.autopilot]
        if hb.autopilot != want:
            raise AutopilotError(
                f"mavlink: robot {self.robot_id}'s autopilot says it is"
                f" {mav.enums['MAV_AUTOPILOT'][hb.autopilot].name}, the swarm file"
                f" {self.config.autopilot!r}"
            )

    # -- commands ---------------------------------------------------------------------------
    def command(self, command: int, *params: float, timeout_s: float | None = None) -> None:
        """COMMAND_LONG and its COMMAND_ACK (within timeout_s, default the config's); anything
        but ACCEPTED is an AutopilotError."""
        result = self.command_result(command, *params, timeout_s=timeout_s)
        if result != mav.MAV_RESULT_ACCEPTED:
            raise AutopilotError(
                f"mavlink: robot {self.robot_id}'s autopilot refused"
                f" {mav.enums['MAV_CMD'][command].name}: {mav.enums['MAV_RESULT'][result].name}"
            )

    def command_result(self, command: int, *params: float, timeout_s: float | None = None) -> int:
        """COMMAND_LONG and the result of its COMMAND_ACK (within timeout_s, default the
        config's; no answer is an AutopilotError)."""
        p = [*params, *[0.0] * (7 - len(params))]
        self.conn.mav.command_long_send(self.system, AUTOPILOT_COMPONENT, command, 0, *p)
        wait = self.config.timeout_s if timeout_s is None else timeout_s
        until = time.monotonic() + wait
        while True:
            ack = self._recv(until, {"COMMAND_ACK"})
            if ack is None:
                raise AutopilotError(
                    f"mavlink: robot {self.robot_id}'s autopilot did not acknowledge"
                    f" {mav.enums['MAV_CMD'][command].name} within {wait:g} s"
                )
            if ack.command == command:
                return ack.result

    def ask_telemetry(self) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL for the streams of TELEMETRY at telemetry_hz (0: not
        asked). A refusal is one line; the autopilot then streams at its own rates."""
        hz = self.config.telemetry_hz
        if hz == 0:
            return
        for msg_id in TELEMETRY:
            result = self.command_result(mav.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)
            if result != mav.MAV_RESULT_ACCEPTED:
                print(
                    f"mavlink: robot {self.robot_id}'s autopilot refused"
                    f" {mav.mavlink_map[msg_id].msgname} at {hz:g} Hz"
                    f" ({mav.enums['MAV_RESULT'][result].name}); it streams at its own rate",
                    file=sys.stderr,
                    flush=True,
                )

    def set_mode(self, name: str, timeout_s: float | None = None) -> None:
        self.command(mav.MAV_CMD_DO_SET_MODE, *self._mode_params(name), timeout_s=timeout_s)

    def _mode_params(self, name: str) -> tuple:
        return (mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, *MODES[self.config.autopilot][name])

    # -- streams ----------------------------------------------------------------------------
    def time_boot_ms(self) -> int:
        return int((time.monotonic() - self.started) * 1000) & 0xFFFFFFFF

    def setpoint(
        self,
        pos: np.ndarray,
        vel: np.ndarray,
        acc: np.ndarray,
        time_boot_ms: int | None = None,
    ) -> None:
        """One SET_POSITION_TARGET_LOCAL_NED from world-frame (3,) position, velocity and
        acceleration (only the velocity with setpoint "velocity")."""
        p, v, a = to_ned(pos), to_ned(vel), to_ned(acc)
        stamp = self.time_boot_ms() if time_boot_ms is None else time_boot_ms
        self.conn.mav.set_position_target_local_ned_send(
            stamp,
            self.system,
            AUTOPILOT_COMPONENT,
            mav.MAV_FRAME_LOCAL_NED,
            TYPE_MASK[self.config.setpoint],
            *map(float, p),
            *map(float, v),
            *map(float, a),
            0.0,
            0.0,
        )

    def vision(self, pos: np.ndarray, yaw: float, usec: int | None = None) -> None:
        """The mocap pose (NED, covariance unknown) as VISION_POSITION_ESTIMATE, or as
        ODOMETRY (frame MAV_FRAME_LOCAL_FRD, child MAV_FRAME_BODY_FRD, the yaw as a quaternion,
        velocities unknown: NaN), as vision_message says."""
        p = [float(x) for x in to_ned(pos)]
        stamp = int(time.time() * 1e6) if usec is None else usec
        cov = [math.nan] + [0.0] * 20
        yaw_ned = yaw_to_ned(yaw)
        if self.config.vision_message == "vision_position_estimate":
            self.conn.mav.vision_position_estimate_send(stamp, *p, 0.0, 0.0, yaw_ned, cov)
            return
        q = [math.cos(yaw_ned / 2), 0.0, 0.0, math.sin(yaw_ned / 2)]  # w, x, y, z
        unknown = [math.nan] * 3
        self.conn.mav.odometry_send(
            stamp,
            mav.MAV_FRAME_LOCAL_FRD,
            mav.MAV_FRAME_BODY_FRD,
            *p,
            q,
            *unknown,
            *unknown,
            cov,
            cov,
            0,  # reset_counter
            mav.MAV_ESTIMATOR_TYPE_MOCAP,
        )

    def set_origin(self) -> tuple[float, float, float]:
        """SET_GPS_GLOBAL_ORIGIN with the configured origin, repeated each second until the
        vehicle answers GPS_GLOBAL_ORIGIN (within timeout_s); the origin it reports, which is
        an earlier one where it had one already (an autopilot takes the first only)."""
        lat, lon, alt = origin_fields(self.config.origin)
        until = time.monotonic() + self.config.timeout_s
        while True:
            self.conn.mav.set_gps_global_origin_send(
                self.system, lat, lon, alt, int(time.time() * 1e6)
            )
            got = self._recv(min(until, time.monotonic() + 1.0), {"GPS_GLOBAL_ORIGIN"})
            if got is not None:
                return (got.latitude * 1e-7, got.longitude * 1e-7, got.altitude * 1e-3)
            if time.monotonic() >= until:
                raise AutopilotError(
                    f"mavlink: robot {self.robot_id}'s autopilot did not report its EKF origin"
                    f" (GPS_GLOBAL_ORIGIN) within {self.config.timeout_s:g} s of"
                    " SET_GPS_GLOBAL_ORIGIN"
                )

    # -- the sequences ----------------------------------------------------------------------
    def engage(
        self,
        hold_pos: np.ndarray,
        stream_s: float = 1.2,
        rate_hz: float = 10.0,
        time_boot_ms: int | None = None,
    ) -> None:
        """From a vehicle on the ground or hovering to one flying the agent's setpoints: PX4
        streams setpoints holding hold_pos (world, (3,)) for stream_s, then OFFBOARD (streamed
        again and asked again while it answers TEMPORARILY_REJECTED, up to timeout_s: a stream
        that reached it with a gap) and arm; ArduPilot GUIDED, arm, and a take-off to takeoff_m
        if it stands on the ground. With an origin configured, it goes first."""
        ap = self.config.autopilot
        zero = np.zeros(3)
        self.ask_telemetry()
        if self.config.origin is not None:
            self.set_origin()
        if ap == "px4":  # PX4 takes OFFBOARD only once setpoints have streamed for > 1 s
            until = time.monotonic() + self.config.timeout_s
            while True:  # bounded by timeout_s: a stream that came late is streamed again
                for _ in range(max(1, round(stream_s * rate_hz))):
                    self.setpoint(hold_pos, zero, zero, time_boot_ms=time_boot_ms)
                    self.drain()
                    time.sleep(1.0 / rate_hz)
                offboard = self._mode_params("OFFBOARD")
                result = self.command_result(mav.MAV_CMD_DO_SET_MODE, *offboard)
                if result != mav.MAV_RESULT_TEMPORARILY_REJECTED or time.monotonic() >= until:
                    break
            if result != mav.MAV_RESULT_ACCEPTED:
                raise AutopilotError(
                    f"mavlink: robot {self.robot_id}'s autopilot refused MAV_CMD_DO_SET_MODE"
                    f" (OFFBOARD): {mav.enums['MAV_RESULT'][result].name}"
                )
            self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
            self.mode, self.armed = "OFFBOARD", True  # as acknowledged; heartbeats follow
            return
        if self.landed is None:  # whether it stands: the vehicle says so once a second
            self._recv(time.monotonic() + self.config.timeout_s, {"EXTENDED_SYS_STATE"})
        try:
            self.set_mode("GUIDED")
        except AutopilotError as exc:
            if self.config.origin is not None:
                raise
            raise AutopilotError(
                f"{exc} (without GPS, ArduPilot holds a position only once it has an EKF"
                " origin: set mavlink.origin)"
            ) from None
        self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        self.mode, self.armed = "GUIDED", True  # as acknowledged; heartbeats follow
        if self.landed is not False:
            self.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, self.config.takeoff_m)

    def stop(self, timeout_s: float | None = None) -> None:
        """Hold or land, as on_stop says."""
        self.set_mode(STOP_MODE[(self.config.autopilot, self.config.on_stop)], timeout_s)

    def close(self) -> None:
        self.conn.close()
