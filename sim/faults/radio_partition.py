"""radio_partition: the robots listed and the rest cannot hear each other (a wall, a hill, two
rooms), while each side still talks within itself. With until_tick it heals.

Applied by the radio.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from sim.faults.base import Fault, Rule

RULE = Rule(
    "radio_partition",
    applied_by="radio",
    needs_robots=True,
    summary="the robots named hear none of the others, nor the others them",
)


def cut_links(faults: Iterable[Fault], tick: int, n: int) -> np.ndarray | None:
    """(n, n) True where a partition cuts the link i <-> j at this tick, or None."""
    cut = None
    for f in faults:
        if f.active(tick):
            side = np.zeros(n, dtype=bool)
            side[list(f.robots)] = True
            links = side[:, None] != side[None, :]
            cut = links if cut is None else cut | links
    return cut
