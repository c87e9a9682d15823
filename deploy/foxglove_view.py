"""The swarm as Foxglove sees it: a live WebSocket view and the run's MCAP recording.

One foxglove-sdk context carries every channel; its sinks are a WebSocket server (the live
view, 127.0.0.1 unless told otherwise) and an MCAP file (`run.mcap`). Channels:

- `/scene` (protobuf `foxglove.SceneUpdate`): the robots as spheres coloured by group (an
  arrow for the heading where the model has one), the links between robots within R, each
  robot's trail, a red halo around each robot a fault's window holds; each entity's metadata
  `tick`.
- `/metrics` (JSON): the task's metrics at the tick (components, hull overlap, r_avg within
  and between groups, success).
- `/health` (JSON): one row per robot (state, loop rate, peers in range, message ages, missed
  commands, watchdog trips).
- `/faults` (JSON): the faults injected live, on every change.
- `/zenswarm/truth`, `/zenswarm/<kind>` for mocap, tx, cmd, status (JSON): the swarm's own
  messages as decoded, with their header (sender, tick, send stamp, sequence).

Every message is logged at its arrival on the observer's wall clock [ns]. `/scene` goes out at
most SCENE_HZ times a second of wall time (each update names its tick); `/metrics` and
`/health` at most METRICS_HZ; `/zenswarm/truth` every tick. The recording holds `scene`
(scene, metrics, health, faults) or `all` (and the swarm's messages).
"""

from __future__ import annotations

import json
import math
import threading
from pathlib import Path

import numpy as np

RECORD = ("none", "scene", "all")
SCENE_TOPICS = ("/scene", "/metrics", "/health", "/faults")
SWARM_KINDS = ("truth", "mocap", "tx", "cmd", "status")
SCENE_HZ = 15.0
METRICS_HZ = 5.0
# How long closing waits for the live server to stop. foxglove-sdk's stop waits for every
# viewer's side of the closing handshake, which a viewer that reads nothing never sends: such a
# viewer is left to the process's exit, so that it cannot hold up the end of a run.
SERVER_STOP_S = 2.0
# group colours (RGBA), cycled for more groups: matplotlib's tab10
PALETTE = [
    (0.12, 0.47, 0.71),
    (1.00, 0.50, 0.05),
    (0.17, 0.63, 0.17),
    (0.84, 0.15, 0.16),
    (0.58, 0.40, 0.74),
    (0.55, 0.34, 0.29),
    (0.89, 0.47, 0.76),
    (0.50, 0.50, 0.50),
    (0.74, 0.74, 0.13),
    (0.09, 0.75, 0.81),
]
FRAME = "world"
ROBOT_DIAMETER_M = 0.6


def _vec_schema(title: str, extra: dict | None = None) -> dict:
    header = {
        "sender": {"type": "integer"},
        "tick": {"type": "integer"},
        "stamp_s": {"type": "number", "description": "send time, sender's monotonic clock [s]"},
        "seq": {"type": "integer"},
    }
    return {"title": title, "type": "object", "properties": header | (extra or {})}


_ARRAY = {"type": "array", "items": {"type": "number"}}
_MATRIX = {"type": "array", "items": _ARRAY}
SCHEMAS = {
    "truth": _vec_schema("zenswarm.Truth", {"pos": _MATRIX, "vel": _MATRIX, "heading": _ARRAY}),
    "mocap": _vec_schema("zenswarm.Mocap", {"pos": _ARRAY, "vel": _ARRAY, "heading": _ARRAY}),
    "tx": _vec_schema("zenswarm.Tx", {"group": {"type": "integer"}, "pos": _ARRAY, "vel": _ARRAY}),
    "cmd": _vec_schema("zenswarm.Cmd", {"accel": _ARRAY}),
    "status": _vec_schema(
        "zenswarm.Status", {"state": {"type": "string"}, "counters": {"type": "object"}}
    ),
    "metrics": {"title": "zenswarm.Metrics", "type": "object"},
    "health": {"title": "zenswarm.Health", "type": "object"},
    "faults": {"title": "zenswarm.Faults", "type": "object"},
}


def _list(a) -> list | None:
    return None if a is None else np.asarray(a, dtype=float).tolist()


def message_json(kind: str, m) -> dict:
    """A decoded swarm message as the JSON of its `/zenswarm/<kind>` channel."""
    h = m.header
    doc = {"sender": h.sender, "tick": h.tick, "stamp_s": h.stamp_s, "seq": h.seq}
    if kind in ("truth", "mocap"):
        doc |= {"pos": _list(m.pos), "vel": _list(m.vel), "heading": _list(m.heading)}
    elif kind == "tx":
        doc |= {"group": m.group, "pos": _list(m.pos), "vel": _list(m.vel)}
    elif kind == "cmd":
        doc |= {"accel": _list(m.accel)}
    elif kind == "status":
        doc |= {"state": m.state, "counters": m.counters}
    return doc


def _finite(x):
    """JSON has no NaN: None in its place."""
    return x if isinstance(x, int | str) or (x is not None and math.isfinite(x)) else None


class FoxgloveSink:
    """An observer's sink (deploy.observe) that logs the swarm to a Foxglove context: a live
    server when `port` is given, an MCAP file when `mcap_path` is (`record` chooses what
    goes into it)."""

    def __init__(
        self,
        spec,
        port: int | None = None,
        host: str = "127.0.0.1",
        mcap_path: Path | None = None,
        record: str = "all",
    ):
        import foxglove
        from foxglove.channels import SceneUpdateChannel

        if record not in RECORD:
            raise ValueError(f"record: {record!r} (choose from {', '.join(RECORD)})")
        self.spec, self.record = spec, record
        self.ctx = foxglove.Context()
        self.server = self.writer = None
        self.scene = SceneUpdateChannel("/scene", context=self.ctx)
        self.json = {
            name: foxglove.Channel(f"/{name}", schema=SCHEMAS[name], context=self.ctx)
            for name in ("metrics", "health", "faults")
        }
        self.swarm = {}
        if record == "all":
            self.swarm = {
                k: foxglove.Channel(f"/zenswarm/{k}", schema=SCHEMAS[k], context=self.ctx)
                for k in SWARM_KINDS
            }
        if mcap_path is not None and record != "none":
            keep = SCENE_TOPICS if record == "scene" else None

            def wanted(channel) -> bool:
                return keep is None or channel.topic in keep

            self.writer = foxglove.open_mcap(
                str(mcap_path), allow_overwrite=True, context=self.ctx, channel_filter=wanted
            )
        if port is not None:
            self.server = foxglove.start_server(
                name=f"zenswarm {spec.swarm}", host=host, port=port, context=self.ctx
            )
        self._scene_at = self._metrics_at = -math.inf
        self._ros2: dict = {}  # a ROS 2 robot's cmd_vel topic -> its channel
        self._colors = [PALETTE[g % len(PALETTE)] for g in spec.scenario.groups]

    @property
    def port(self) -> int | None:
        return None if self.server is None else self.server.port

    # -- the observer's callbacks -------------------------------------------------------------

    def on_message(self, kind: str, robot, m, stamp_ns: int) -> None:
        if kind == "cmd_vel":
            self._cmd_vel(m, stamp_ns)
            return
        channel = self.swarm.get(kind)
        if channel is not None:
            channel.log(message_json(kind, m), log_time=stamp_ns)

    def _cmd_vel(self, m, stamp_ns: int) -> None:
        """A ROS 2 robot's cmd_vel on its own topic, as ROS 2 carries it (CDR, ros2msg schema):
        Foxglove decodes it as it would a rosbag2's."""
        if not self.swarm:
            return
        channel = self._ros2.get(m.topic)
        if channel is None:
            import foxglove

            name, text = m.cmd.type_name, m.cmd.msgdef
            schema = foxglove.Schema(name=name, encoding="ros2msg", data=text.encode())
            channel = foxglove.Channel(
                m.topic, schema=schema, message_encoding="cdr", context=self.ctx
            )
            self._ros2[m.topic] = channel
        channel.log(m.cdr, log_time=stamp_ns)

    def on_tick(self, state, stamp_ns: int) -> None:
        """The scene at SCENE_HZ and the metrics and health at METRICS_HZ (wall clock), and
        all three at the run's last ticks, so that a recording ends with the swarm's end."""
        now_s = stamp_ns * 1e-9
        last = state.at_last_tick
        if last or now_s - self._scene_at >= 1.0 / SCENE_HZ:
            self._scene_at = now_s
            self.scene.log(self.scene_update(state, stamp_ns), log_time=stamp_ns)
        if last or now_s - self._metrics_at >= 1.0 / METRICS_HZ:
            self._metrics_at = now_s
            metrics = {k: _finite(v) for k, v in state.metrics().items()}
            self.json["metrics"].log({"tick": state.tick, **metrics}, log_time=stamp_ns)
            self.json["health"].log(
                {"tick": state.tick, "robots": state.health(now_s)}, log_time=stamp_ns
            )

    def on_faults(self, faults, stamp_ns: int) -> None:
        self.json["faults"].log({"faults": faults}, log_time=stamp_ns)

    # -- the scene ---------------------------------------------------------------------------

    def scene_update(self, state, stamp_ns: int):
        from foxglove.messages import (
            ArrowPrimitive,
            Color,
            KeyValuePair,
            LinePrimitive,
            LinePrimitiveLineType,
            Point3,
            Pose,
            Quaternion,
            SceneEntity,
            SceneUpdate,
            SpherePrimitive,
            Timestamp,
            Vector3,
        )

        def point(p) -> Point3:
            return Point3(x=float(p[0]), y=float(p[1]), z=float(p[2]) if len(p) > 2 else 0.0)

        stamp = Timestamp(sec=stamp_ns // 1_000_000_000, nsec=stamp_ns % 1_000_000_000)
        meta = [KeyValuePair(key="tick", value=str(state.tick))]
        d = ROBOT_DIAMETER_M
        spheres, arrows, trails = [], [], []
        for i, p in enumerate(state.pos):
            if not np.isfinite(p).all():
                continue
            color = Color(r=self._colors[i][0], g=self._colors[i][1], b=self._colors[i][2], a=1.0)
            at = _vector(p)
            pose = Pose(position=at, orientation=Quaternion(w=1.0))
            spheres.append(SpherePrimitive(pose=pose, size=Vector3(x=d, y=d, z=d), color=color))
            if state.heading is not None:
                yaw = float(state.heading[i])
                turn = Quaternion(z=math.sin(yaw / 2), w=math.cos(yaw / 2))
                arrows.append(
                    ArrowPrimitive(
                        pose=Pose(position=at, orientation=turn),
                        shaft_length=d,
                        shaft_diameter=d / 6,
                        head_length=d / 2,
                        head_diameter=d / 3,
                        color=color,
                    )
                )
            trail = list(state.trails[i])
            if len(trail) > 1:
                faded = Color(
                    r=self._colors[i][0], g=self._colors[i][1], b=self._colors[i][2], a=0.5
                )
                trails.append(
                    LinePrimitive(
                        type=LinePrimitiveLineType.LineStrip,
                        thickness=0.05,
                        points=[point(q) for q in trail],
                        color=faded,
                    )
                )
        hit = [i for i, kinds in enumerate(state.fault_kinds()) if kinds]
        red = Color(r=0.9, g=0.1, b=0.1, a=0.35)
        marks = [  # a fault's window: a red halo around each robot it hits
            SpherePrimitive(
                pose=Pose(position=_vector(state.pos[i]), orientation=Quaternion(w=1.0)),
                size=Vector3(x=2.5 * d, y=2.5 * d, z=2.5 * d),
                color=red,
            )
            for i in hit
            if np.isfinite(state.pos[i]).all()
        ]
        pairs = state.links()
        links = [
            LinePrimitive(
                type=LinePrimitiveLineType.LineList,
                thickness=0.03,
                points=[point(state.pos[k]) for pair in pairs for k in pair],
                color=Color(r=0.6, g=0.6, b=0.6, a=0.6),
            )
        ]

        def entity(name, **prims):
            return SceneEntity(timestamp=stamp, frame_id=FRAME, id=name, metadata=meta, **prims)

        return SceneUpdate(
            entities=[
                entity("robots", spheres=spheres, arrows=arrows),
                entity("links", lines=links),
                entity("trails", lines=trails),
                entity("faults", spheres=marks),
            ]
        )

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None
        if self.server is not None:
            server, self.server = self.server, None
            stopping = threading.Thread(target=server.stop, name="view-stop", daemon=True)
            stopping.start()
            stopping.join(SERVER_STOP_S)
            if stopping.is_alive():
                print(
                    f"view: a viewer did not close its connection within {SERVER_STOP_S:g} s;"
                    " it is dropped",
                    flush=True,
                )


def _vector(p):
    from foxglove.messages import Vector3

    return Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2]) if len(p) > 2 else 0.0)


def read_json_channel(path: Path, topic: str) -> list[tuple[int, dict]]:
    """(log time [ns], message) of one JSON channel of a recording, in order (with mcap)."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [
            (m.log_time, json.loads(m.data))
            for _, _, m in make_reader(f).iter_messages(topics=[topic])
        ]
