"""A run's progress, from the sim server to the launcher: the sim server writes its tick, the
robots' positions and its command counts to a small file at most twice a second (atomically:
a new file renamed over the old), and the launcher, which polls its processes anyway, reads it
and shows the tick, the robots commanding and the task's metrics. The sim server's loop pays a
file write every half second, never a metric."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

EVERY_S = 0.5
PROGRESS_FILE = "progress.json"  # in the run directory, while the run goes


class ProgressWriter:
    def __init__(self, path: Path | None, every_s: float = EVERY_S) -> None:
        self.path, self.every_s = path, every_s
        self.due = 0.0

    def maybe(self, tick: int, ticks: int, pos: np.ndarray, alive, commanding: int, missed: int):
        """Write the progress if half a second has passed since the last write (or `tick` is
        the run's last). alive: a callable giving the robots not seen dead (asked only then)."""
        now = time.monotonic()
        if self.path is None or (now < self.due and tick < ticks - 1):
            return
        self.due = now + self.every_s
        doc = {"tick": tick, "ticks": ticks, "alive": alive(), "commanding": commanding}
        doc["missed"] = missed
        doc["pos"] = np.asarray(pos, dtype=float).round(4).tolist()
        part = self.path.with_name(self.path.name + ".part")
        part.write_text(json.dumps(doc))
        os.replace(part, self.path)


def read_progress(path: Path) -> dict | None:
    """The last progress written, or None (none yet, or not readable)."""
    try:
        doc = json.loads(path.read_text())
        counts = {k: int(doc[k]) for k in ("tick", "ticks", "alive", "commanding", "missed")}
        return counts | {"pos": np.asarray(doc["pos"], dtype=float)}
    except (OSError, ValueError, KeyError, TypeError):
        return None
