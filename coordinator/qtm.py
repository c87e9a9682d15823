"""The coordinator's Qualisys source: 6-DOF bodies from a QTM RT server, with qtm-rt (Qualisys's
own SDK), as the robots' poses.

`QtmSource` (a coordinator.sources.FrameSource) connects (with a deadline: no server, one line
naming host and port), reads the 6-DOF body names and finds each robot's (`body` with `{id}`; a
body QTM does not track, one line naming it and the ones it does), and streams every frame:
positions in mm become metres, the heading is the rotation about z (QTM's matrix is sent column
by column), and an untracked body (NaN) stays NaN for the coordinator to treat as a dropout.
The stamp is the frame's arrival here (QTM's own is on QTM's clock). qtm-rt is asyncio: its
loop runs on a thread of its own.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time
import xml.etree.ElementTree as ET

import numpy as np

from agent.errors import ConfigError
from coordinator.sources import FrameSource, OnFrame, missing_body

# How long it tries to reach the server (a simulated run's starts beside it) [s].
CONNECT_TIMEOUT_S = 10.0
RETRY_S = 0.2
RT_VERSION = "1.25"


def body_names(xml_text: str) -> list[str]:
    """The 6-DOF body names of QTM's `getparameters 6d` answer, in index order."""
    try:
        root = ET.fromstring(xml_text)
    except ET.ParseError as exc:
        raise ConfigError(f"mocap: QTM's 6-DOF parameters do not parse ({exc})") from None
    return [(n.text or "").strip() for n in root.iter("Name") if n.text]


def frame_arrays(bodies, index: list[int], dim: int) -> tuple[np.ndarray, np.ndarray]:
    """Positions (N, D) [m] and headings (N,) [rad] of the robots' bodies in one 6D frame."""
    pos = np.array([bodies[i][0] for i in index], dtype=np.float64)[:, :dim] * 1e-3
    rot = np.array([bodies[i][1].matrix for i in index], dtype=np.float64)
    return pos, np.arctan2(rot[:, 1], rot[:, 0])  # column-major: R[1, 0], R[0, 0]


class QtmSource(FrameSource):
    def __init__(
        self, host: str, port: int, names: list[str], dim: int, on_frame: OnFrame | None = None
    ):
        import qtm_rt

        super().__init__()
        self.qtm_rt, self.host, self.port, self.names, self.dim = qtm_rt, host, port, names, dim
        if on_frame is not None:
            self.attach(on_frame)
        self.loop = asyncio.new_event_loop()
        self.ready = threading.Event()
        self.error: BaseException | None = None
        self.connection = None
        self.thread = threading.Thread(target=self._run, name="qtm", daemon=True)
        self.thread.start()
        if not self.ready.wait(2 * CONNECT_TIMEOUT_S + 5.0):
            self.error = ConfigError(f"mocap: QTM at {host}:{port} did not answer in time")
        if self.error is not None:
            self.close()
            raise self.error

    def _run(self) -> None:
        asyncio.set_event_loop(self.loop)
        try:
            self.loop.run_until_complete(self._start())
        except BaseException as exc:  # reported to the constructor, which raises it
            self.error = exc if isinstance(exc, ConfigError) else ConfigError(f"mocap: {exc}")
            self.ready.set()
            return
        self.ready.set()
        self.loop.run_forever()

    async def _start(self) -> None:
        where = f"{self.host}:{self.port}"
        deadline = time.monotonic() + CONNECT_TIMEOUT_S
        while self.connection is None and time.monotonic() < deadline:
            self.connection = await self.qtm_rt.connect(
                self.host, self.port, version=RT_VERSION, timeout=CONNECT_TIMEOUT_S
            )
            if self.connection is None:
                await asyncio.sleep(RETRY_S)
        if self.connection is None:
            raise ConfigError(f"mocap: no QTM RT server answers at {where}")
        tracked = body_names(await self.connection.get_parameters(parameters=["6d"]))
        error = missing_body(f"QTM at {where}", self.names, tracked)
        if error:
            raise ConfigError(error)
        index = [tracked.index(n) for n in self.names]

        def on_packet(packet) -> None:
            arrived = time.monotonic()
            _, bodies = packet.get_6d()
            pos, heading = frame_arrays(bodies, index, self.dim)
            self.deliver(packet.framenumber, arrived, pos, heading)

        await self.connection.stream_frames(components=["6d"], on_packet=on_packet)

    def _close(self) -> None:
        if self.connection is not None and self.loop.is_running():
            done = asyncio.run_coroutine_threadsafe(self._stop(), self.loop)
            with contextlib.suppress(Exception):  # a connection already gone: nothing to stop
                done.result(timeout=2.0)
        if self.loop.is_running():
            self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(timeout=2.0)

    async def _stop(self) -> None:
        try:
            await self.connection.stream_frames_stop()
        finally:
            self.connection.disconnect()
