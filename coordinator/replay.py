"""Mocap logs: what `zenswarm mocap --record FILE` writes as the frames come, and what the
`replay` source (`mocap.source = "replay"`, `mocap.file`) plays back at its own timestamps.

A log is CSV, one row a body a frame, with this header:

    time_s,frame,body,x_m,y_m,z_m,heading_rad

time_s is the frame's time since the log's first frame [s], frame the mocap system's frame
number, body the rigid body's name, x/y/z its position [m] (z 0 for a 2D swarm) and heading_rad
its rotation about z. An untracked body is `nan`. Rows are flushed as they come (every
FLUSH_EVERY frames and at the end), so a recording cut short keeps what it had.
"""

from __future__ import annotations

import csv
import os
import threading
import time
from pathlib import Path

import numpy as np

from agent.errors import ConfigError
from coordinator.sources import FrameSource, missing_body

HEADER = ["time_s", "frame", "body", "x_m", "y_m", "z_m", "heading_rad"]
FLUSH_EVERY = 100  # frames
MAX_LOG_BYTES = 2**30  # a log to replay is read whole: at most 1 GiB (some 4 h of 20 bodies)


class MocapLog:
    """Writes frames (coordinator.sources.FrameSource.record_to) to a log file."""

    def __init__(self, path: Path, names: list[str]):
        self.path, self.names = Path(path), list(names)
        try:
            self.file = self.path.open("w", newline="")
        except OSError as exc:
            raise ConfigError(f"record: cannot write {self.path} ({exc.strerror})") from None
        self.file.write(",".join(HEADER) + "\n")
        self.first_s: float | None = None
        self.frames = 0

    def write(self, frame: int, stamp_s: float, pos: np.ndarray, heading: np.ndarray) -> None:
        if self.first_s is None:
            self.first_s = stamp_s
        t = stamp_s - self.first_s
        xyz = np.zeros((len(pos), 3))
        xyz[:, : pos.shape[1]] = pos
        self.file.write(
            "".join(
                f"{t:.6f},{frame},{name},{x:.6f},{y:.6f},{z:.6f},{h:.6f}\n"
                for name, (x, y, z), h in zip(self.names, xyz, heading, strict=True)
            )
        )
        self.frames += 1
        if self.frames % FLUSH_EVERY == 0:
            self.file.flush()

    def close(self) -> None:
        self.file.close()


def read_log(path: Path, names: list[str], dim: int):
    """A log's frames for the robots' bodies `names`: (times [s] (F,), frame numbers (F,),
    positions (F, N, D) [m], headings (F, N) [rad]); ConfigError naming the file, the line and
    the field of anything wrong."""
    path = Path(path)
    try:
        size = os.path.getsize(path)
    except OSError:
        raise ConfigError(f"mocap: file {str(path)!r}: no such file") from None
    if size > MAX_LOG_BYTES:
        raise ConfigError(f"mocap: file {str(path)!r} is {size / 2**30:.1f} GiB (at most 1)")
    index = {name: i for i, name in enumerate(names)}
    times, numbers, rows = [], [], []  # rows: (frame index, body index, x, y, z, heading)
    seen: set[str] = set()
    with path.open(newline="") as f:
        reader = csv.reader(f)
        if next(reader, None) != HEADER:
            raise ConfigError(
                f"mocap: file {str(path)!r} is no mocap log (its header is not {','.join(HEADER)})"
            )
        for line, row in enumerate(reader, start=2):
            where = f"mocap: file {str(path)!r} line {line}"
            if len(row) != len(HEADER):
                raise ConfigError(f"{where}: {len(row)} fields, not {len(HEADER)}")
            try:
                t, frame = float(row[0]), int(row[1])
                values = [float(v) for v in row[3:]]
            except ValueError as exc:
                raise ConfigError(f"{where}: {exc}") from None
            if not np.isfinite(t):
                raise ConfigError(f"{where}: time_s {row[0]!r} is not a time")
            if not numbers or frame != numbers[-1]:
                if times and t < times[-1]:
                    raise ConfigError(
                        f"{where}: time_s {t:g} goes back (the frame before: {times[-1]:g})"
                    )
                times.append(t)
                numbers.append(frame)
            seen.add(row[2])
            if row[2] in index:
                rows.append((len(numbers) - 1, index[row[2]], *values))
    error = missing_body(f"the log {str(path)!r}", names, sorted(seen))
    if error:
        raise ConfigError(error)
    pos = np.full((len(numbers), len(names), dim), np.nan)
    heading = np.full((len(numbers), len(names)), np.nan)
    if rows:
        table = np.array(rows)
        k, i = table[:, 0].astype(int), table[:, 1].astype(int)
        pos[k, i] = table[:, 2 : 2 + dim]
        heading[k, i] = table[:, 5]
    return np.array(times), np.array(numbers, dtype=np.int64), pos, heading


class ReplaySource(FrameSource):
    """A mocap log played back: frame k goes out (time_s[k] − time_s[0]) after the coordinator
    attached, stamped with this host's clock as it goes; after the last frame, none come (the
    agents' watchdogs brake their robots)."""

    def __init__(self, path: Path, names: list[str], dim: int):
        super().__init__()
        self.times, self.numbers, self.pos, self.heading = read_log(path, names, dim)
        self.stop = threading.Event()
        self.done = threading.Event()
        self.thread = threading.Thread(target=self._play, name="replay", daemon=True)

    def attach(self, on_frame) -> None:
        super().attach(on_frame)
        if not self.thread.is_alive() and not self.done.is_set():
            self.thread.start()

    def _play(self) -> None:
        start = time.monotonic()
        for k in range(len(self.times)):
            due = start + (self.times[k] - self.times[0])
            if self.stop.wait(max(0.0, due - time.monotonic())):
                break
            self.deliver(int(self.numbers[k]), time.monotonic(), self.pos[k], self.heading[k])
        self.done.set()

    def _close(self) -> None:
        self.stop.set()
        if self.thread.is_alive():
            self.thread.join(timeout=2.0)
