"""The coordinator's libmotioncapture source (`mocap.source = "motioncapture"`): Vicon,
OptiTrack, Qualisys, VRPN, NOKOV and the others of libmotioncapture (the library Crazyswarm2
uses), through its Python binding `motioncapture` (an optional extra: `pip install
'zenswarm[motioncapture]'`).

libmotioncapture's connect can block for ever when no server answers, and it holds the GIL
while it does, so it runs in a child process of its own (`python -m coordinator.mc`), which
the kernel stops when the coordinator dies (PR_SET_PDEATHSIG). The child connects, checks the
robots' bodies on the first frame, and then writes every frame to its stdout as one binary
record: `<qd frame number, stamp [s, monotonic]>` then per robot x, y, z [m] and the
quaternion w, x, y, z (float64; NaN: the body is not in the frame). The binding gives no frame
number or time stamp of its own: the child counts frames and stamps each as it gets it. No
first frame within CONNECT_TIMEOUT_S: the child is killed by its PID and the coordinator
fails with one line.
"""

from __future__ import annotations

import collections
import contextlib
import json
import os
import signal
import struct
import subprocess
import sys
import threading
import time

import numpy as np

from agent.errors import ConfigError
from coordinator.sources import FrameSource, heading_of_quaternion, missing_body

CONNECT_TIMEOUT_S = 10.0
HEAD = struct.Struct("<qd")
FIELDS = 7  # x, y, z, qw, qx, qy, qz
ERROR_PREFIX = "mocap: "
ERROR_LINES = 20  # of the child's stderr, kept


def available() -> bool:
    try:
        import motioncapture  # noqa: F401
    except ImportError:
        return False
    return True


class MotionCaptureSource(FrameSource):
    def __init__(self, system: str, options: dict[str, str], names: list[str], dim: int):
        super().__init__()
        if not available():
            raise ConfigError(
                "mocap: source 'motioncapture' needs libmotioncapture's Python binding:"
                " pip install 'zenswarm[motioncapture]'"
            )
        self.system, self.names, self.dim = system, list(names), dim
        self.where = f"{system} at {options.get('hostname', '?')}"
        self.record = HEAD.size + 8 * FIELDS * len(names)
        parent = os.getpid()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "coordinator.mc", system, json.dumps(options), *names],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            preexec_fn=lambda: _die_with(parent),
        )
        self.first = threading.Event()
        # The child's last lines on stderr, read as they come: a pipe nobody reads fills and
        # blocks the child (libmotioncapture's backends warn there).
        self.errors: collections.deque[str] = collections.deque(maxlen=ERROR_LINES)
        self.threads = [
            threading.Thread(target=self._read, name="motioncapture", daemon=True),
            threading.Thread(target=self._read_errors, name="motioncapture-err", daemon=True),
        ]
        for thread in self.threads:
            thread.start()
        if not self.first.wait(CONNECT_TIMEOUT_S):
            error = self._child_error()
            self._close()
            raise ConfigError(
                error
                or f"mocap: no {self.where} answered within {CONNECT_TIMEOUT_S:g} s"
                " (libmotioncapture gave no frame)"
            )
        if self.frames + self.unattached == 0:  # its output ended before a frame: it is ending
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(timeout=5.0)
            error = self._child_error()
            self._close()
            raise ConfigError(error or f"mocap: libmotioncapture's {self.system} ended at once")

    def _read(self) -> None:
        out = self.proc.stdout
        while True:
            data = out.read(self.record)
            if len(data) < self.record:  # the child ended (an error, or a stop)
                self.first.set()
                return
            frame, stamp = HEAD.unpack_from(data)
            body = np.frombuffer(data, dtype="<f8", offset=HEAD.size).reshape(-1, FIELDS)
            pos = body[:, : self.dim].copy()
            heading = heading_of_quaternion(body[:, 3], body[:, 4], body[:, 5], body[:, 6])
            self.deliver(frame, stamp, pos, heading)
            self.first.set()

    def _read_errors(self) -> None:
        for line in self.proc.stderr:  # ends when the child does
            self.errors.append(line.decode(errors="replace").strip())

    def _child_error(self) -> str | None:
        """The child's one-line error, once it has ended with one."""
        if self.proc.poll() is None:
            return None
        self.threads[1].join(timeout=2.0)  # the lines it wrote before it ended
        lines = [line for line in self.errors if line.startswith(ERROR_PREFIX)]
        return lines[-1] if lines else None

    def _close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()  # by its PID: it may be blocked in a connect
        with contextlib.suppress(subprocess.TimeoutExpired):  # SIGKILL is not refused
            self.proc.wait(timeout=5.0)
        for thread in self.threads:
            thread.join(timeout=2.0)
        for pipe in (self.proc.stdout, self.proc.stderr):
            pipe.close()


def _die_with(parent: int) -> None:
    from deploy.processes import die_with_parent

    die_with_parent(parent, signal.SIGKILL)


def _child(system: str, options: dict[str, str], names: list[str]) -> int:
    """The child: connect, check the bodies, stream frames to stdout until it is stopped."""
    import motioncapture

    try:
        mc = motioncapture.connect(system, options)
    except Exception as exc:  # libmotioncapture's own, of every kind
        print(
            f"{ERROR_PREFIX}libmotioncapture could not connect to {system}: {exc}", file=sys.stderr
        )
        return 2
    out = sys.stdout.buffer
    record = np.full((len(names), FIELDS), np.nan)
    for frame in range(2**62):  # bounded by the parent, which kills this process
        mc.waitForNextFrame()
        stamp = time.monotonic()
        bodies = mc.rigidBodies
        if frame == 0:
            error = missing_body(f"{system}", names, sorted(bodies))
            if error:
                print(error, file=sys.stderr)
                return 2
        record.fill(np.nan)
        for i, name in enumerate(names):
            body = bodies.get(name)
            if body is not None:
                q = body.rotation
                record[i, :3] = body.position
                record[i, 3:] = (q.w, q.x, q.y, q.z)
        try:
            out.write(HEAD.pack(frame, stamp) + record.astype("<f8").tobytes())
            out.flush()
        except BrokenPipeError:  # the coordinator has gone
            return 0
    return 0


if __name__ == "__main__":
    raise SystemExit(_child(sys.argv[1], json.loads(sys.argv[2]), sys.argv[3:]))
