"""The coordinator's motion-capture systems (`mocap.source` other than "sim").

Every source connects when it is made, within a deadline, finds each robot's body by name (a
body the system does not track: one line naming it and those it does) and then hands every
frame to `on_frame(frame number, stamp [s, this host's monotonic clock], positions (N, D) [m],
headings (N,) [rad])`, NaN where a body is untracked. It is opened before the coordinator's
Zenoh session, so a mocap system that is not there costs one line and starts nothing; frames
that come before a coordinator attaches are counted and dropped.

    qtm            Qualisys Track Manager's RT protocol, with qtm-rt (coordinator.qtm)
    motioncapture  libmotioncapture: Vicon, OptiTrack, Qualisys, VRPN, ... (coordinator.mc)
    replay         a recorded mocap log at its own timestamps (coordinator.replay)
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from sim.spec import RunSpec

OnFrame = Callable[[int, float, np.ndarray, np.ndarray], None]


class FrameSource:
    """What every source shares: the frame count, the coordinator's callback, a recording,
    and a close that may be called more than once (`_close`, each source's own, runs once)."""

    def __init__(self) -> None:
        self.frames = 0  # frames handed on
        self.unattached = 0  # frames that came before a coordinator attached
        self._on_frame: OnFrame | None = None
        self._log = None  # coordinator.replay.MocapLog: every frame, as it comes
        self._lock = threading.Lock()
        self._closed = False

    def attach(self, on_frame: OnFrame) -> None:
        with self._lock:
            self._on_frame = on_frame

    def record_to(self, log) -> None:
        with self._lock:
            self._log = log

    def deliver(self, frame: int, stamp_s: float, pos: np.ndarray, heading: np.ndarray) -> None:
        with self._lock:
            on_frame, log = self._on_frame, self._log
        if log is not None:
            log.write(frame, stamp_s, pos, heading)
        if on_frame is None:
            self.unattached += 1
            return
        self.frames += 1
        on_frame(frame, stamp_s, pos, heading)

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            log = self._log
        try:
            self._close()
        finally:
            if log is not None:
                log.close()

    def _close(self) -> None:  # pragma: no cover - every source has its own
        raise NotImplementedError


def heading_of_quaternion(w, x, y, z) -> np.ndarray:
    """The rotation about z (yaw) [rad] of unit quaternions (w, x, y, z), elementwise."""
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def missing_body(where: str, wanted: list[str], tracked: list[str]) -> str | None:
    """The one-line error for the first robot body a system does not track, or None."""
    missing = [n for n in wanted if n not in tracked]
    if not missing:
        return None
    return (
        f"mocap: {where} tracks no body {missing[0]!r}"
        f" (it tracks {', '.join(map(repr, tracked)) or 'none'})"
    )


def open_source(spec: RunSpec) -> FrameSource | None:
    """The mocap system a run spec names, connected; None for the simulator's truth."""
    names, dim = spec.body_names(), spec.scenario.dim
    if spec.mocap_source == "qtm":
        from coordinator.qtm import QtmSource

        return QtmSource(spec.mocap_host, spec.mocap_port, names, dim)
    if spec.mocap_source == "motioncapture":
        from coordinator.mc import MotionCaptureSource

        return MotionCaptureSource(spec.mocap_system, spec.mocap_options_for_connect(), names, dim)
    if spec.mocap_source == "replay":
        from coordinator.replay import ReplaySource

        return ReplaySource(spec.mocap_file, names, dim)
    return None
