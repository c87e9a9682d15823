"""radio_loss: each delivery j -> i is lost with probability `rate`, independently per link
and tick (seeded), as a congested or shadowed radio loses packets. Robots left out mean every
link; with robots, only links to or from them.

Applied by the radio.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from sim.faults.base import Fault, Param, Rule

RULE = Rule(
    "radio_loss",
    applied_by="radio",
    param=Param(
        "rate", lambda v: 0.0 <= v < 1.0, "a rate in [0, 1)", help="the loss rate of each delivery"
    ),
    summary="the radio loses each delivery with this rate in the window",
)


def link_rates(faults: Iterable[Fault], tick: int, n: int, base: float) -> np.ndarray:
    """(n, n) loss rate of each link i <- j at tick: the worst of the base rate and the faults."""
    rates = np.full((n, n), float(base))
    for f in faults:
        if f.active(tick):
            on = np.ones(n, dtype=bool)
            if f.robots:
                on[:] = False
                on[list(f.robots)] = True
            links = on[:, None] | on[None, :]
            rates = np.where(links, np.maximum(rates, f.value), rates)
    return rates


def drop(heard: np.ndarray, rates: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The links still heard after the losses (one draw per link, so seeded runs repeat)."""
    draws = rng.random(heard.shape)
    return heard & (draws >= rates)
