"""A Qualisys Track Manager stand-in: the simulator's robots served over QTM's real-time (RT)
protocol, so that a simulated run takes the lab's whole path (simulator → QTM protocol →
coordinator → agents) and the coordinator's `qtm` source is the one a lab uses with a real QTM.

What it speaks (RT protocol 1.25 over TCP, little endian): every packet is `<II size, type>`
then its body; commands arrive NUL-terminated as type 1. It answers `version`, `qtmversion`,
`byteorder`, `getparameters 6d` (the XML of the 6-DOF bodies, in index order),
`getcurrentframe 6d` and `streamframes ... 6d` / `streamframes stop` (the current frame at once,
or before the first one a no-more-data packet, as QTM sends when it is not measuring); anything
else gets an error packet. A data packet is `<qII timestamp [µs], frame number, component
count>`, then the 6D component `<II size, 5>`, `<ihh body count, 2D drop rate, out-of-sync
rate>` and per body its position in **mm** (3 float32) and its rotation matrix (9 float32,
column by column). An untracked body is NaN, as in QTM.

The sim server calls `frame(...)` with every truth it publishes: lockstep's frame number is the
tick, so the coordinator's poses keep their tick.
"""

from __future__ import annotations

import socket
import struct
import threading
import time
from collections.abc import Sequence

import numpy as np

HEADER = struct.Struct("<II")
DATA_HEAD = struct.Struct("<qII")
COMPONENT_HEAD = struct.Struct("<II")
BODIES_HEAD = struct.Struct("<ihh")
PACKET_ERROR, PACKET_COMMAND, PACKET_XML, PACKET_DATA, PACKET_NO_MORE_DATA = 0, 1, 2, 3, 4
COMPONENT_6D = 5
MAX_COMMAND_BYTES = 4096
ACCEPT_POLL_S = 0.2


def body_record(pos_m: np.ndarray, heading_rad: np.ndarray) -> bytes:
    """Each body's position [mm] and its rotation about z as QTM's 9-float matrix."""
    n = len(pos_m)
    c, s = np.cos(heading_rad), np.sin(heading_rad)
    rot = np.zeros((n, 9), np.float32)
    rot[:, 0], rot[:, 1], rot[:, 3], rot[:, 4], rot[:, 8] = c, s, -s, c, 1.0  # column major
    xyz = np.zeros((n, 3), np.float32)
    xyz[:, : pos_m.shape[1]] = pos_m * 1e3
    return np.concatenate([xyz, rot], axis=1).astype("<f4").tobytes()


def packet(kind: int, body: bytes) -> bytes:
    return HEADER.pack(HEADER.size + len(body), kind) + body


def command_packet(text: str, kind: int = PACKET_COMMAND) -> bytes:
    return packet(kind, text.encode() + b"\0")


def parameters_xml(names: Sequence[str]) -> str:
    bodies = "".join(f"<Body><Name>{n}</Name><Enabled>true</Enabled></Body>" for n in names)
    return (
        "<QTM_Parameters_Ver_1.25><The_6D>"
        f"<Bodies>{len(names)}</Bodies>{bodies}"
        "</The_6D></QTM_Parameters_Ver_1.25>"
    )


class QtmServer:
    """Serves the 6D bodies `names` on host:port; `frame` sends every streaming client a frame."""

    def __init__(
        self, names: Sequence[str], host: str = "127.0.0.1", port: int = 22223, frames: int = 0
    ):
        self.names = list(names)
        # When frame k began to go out (monotonic [s]), for the first `frames` frames: the
        # start of the mocap-to-command latency.
        self.sent_at = np.full(frames, np.nan)
        self.lock = threading.Lock()
        self.clients: dict[socket.socket, bool] = {}  # connection -> streaming
        self.last: bytes | None = None  # the newest data packet, for getcurrentframe
        self.frames_sent = 0
        self.stop = threading.Event()
        self.sock = socket.create_server((host, port))
        self.sock.settimeout(ACCEPT_POLL_S)
        self.port = self.sock.getsockname()[1]
        self.threads = [threading.Thread(target=self._accept, name="qtm-accept", daemon=True)]
        self.threads[0].start()

    def frame(self, number: int, stamp_us: int, pos_m: np.ndarray, heading_rad: np.ndarray):
        """One frame of every body (pos (N, D) [m], heading (N,) [rad]; NaN: untracked)."""
        body = (
            DATA_HEAD.pack(stamp_us, number, 1)
            + COMPONENT_HEAD.pack(
                COMPONENT_HEAD.size + BODIES_HEAD.size + 48 * len(pos_m), COMPONENT_6D
            )
            + BODIES_HEAD.pack(len(pos_m), 0, 0)
            + body_record(pos_m, heading_rad)
        )
        data = packet(PACKET_DATA, body)
        if 0 <= number < len(self.sent_at):
            self.sent_at[number] = time.monotonic()
        with self.lock:
            self.last = data
            streaming = [c for c, on in self.clients.items() if on]
        for conn in streaming:
            self._send(conn, data)
        self.frames_sent += 1

    def _accept(self) -> None:
        while not self.stop.is_set():
            try:
                conn, _ = self.sock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            conn.settimeout(ACCEPT_POLL_S)
            # Each frame out at once: with Nagle's algorithm a frame written while the last is
            # unacknowledged waits for the client's delayed ACK (up to tens of ms).
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self.lock:
                self.clients[conn] = False
            t = threading.Thread(target=self._serve, args=(conn,), name="qtm-client", daemon=True)
            self.threads.append(t)
            t.start()

    def _serve(self, conn: socket.socket) -> None:
        self._send(conn, command_packet("QTM RT Interface connected"))
        buf = b""
        while not self.stop.is_set():
            try:
                chunk = conn.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                break
            if not chunk:
                break
            buf += chunk
            while len(buf) >= HEADER.size:
                size, kind = HEADER.unpack_from(buf)
                if size < HEADER.size or size > MAX_COMMAND_BYTES:
                    buf = b""  # not the RT protocol: drop what came
                    break
                if len(buf) < size:
                    break
                body, buf = buf[HEADER.size : size], buf[size:]
                if kind == PACKET_COMMAND:
                    self._command(conn, body.rstrip(b"\0").decode(errors="replace").strip())
        with self.lock:
            self.clients.pop(conn, None)
        conn.close()

    def _command(self, conn: socket.socket, text: str) -> None:
        words = text.lower().split()
        if not words:
            return
        if words[0] == "version":
            self._send(conn, command_packet(f"Version set to {words[-1]}"))
        elif words[0] == "qtmversion":
            self._send(conn, command_packet("QTM Version is 2024.2 (zenswarm stand-in)"))
        elif words[0] == "byteorder":
            self._send(conn, command_packet("Byte order is little endian"))
        elif words[0] == "getparameters" and "6d" in words[1:]:
            self._send(conn, command_packet(parameters_xml(self.names), PACKET_XML))
        elif words[0] == "getcurrentframe" and "6d" in words[1:]:
            with self.lock:
                last = self.last
            self._send(conn, last or command_packet("No frame yet", PACKET_ERROR))
        elif words[0] == "streamframes" and words[1:2] == ["stop"]:
            with self.lock:
                self.clients[conn] = False
        elif words[0] == "streamframes" and "6d" in words[1:]:
            with self.lock:
                self.clients[conn] = True
                last = self.last
            # the current frame at once, or, before the first one, what QTM says when it is
            # not measuring: the stream is open and frames follow as they come
            self._send(conn, last or packet(PACKET_NO_MORE_DATA, b""))
        else:
            self._send(conn, command_packet(f"Command not supported: {text}", PACKET_ERROR))

    def _send(self, conn: socket.socket, data: bytes) -> None:
        try:
            conn.sendall(data)
        except OSError:
            with self.lock:
                self.clients.pop(conn, None)

    def close(self) -> None:
        self.stop.set()
        self.sock.close()
        with self.lock:
            conns = list(self.clients)
        for conn in conns:
            conn.close()
        for t in self.threads:
            t.join(timeout=2.0)
