"""The paper's published test configurations: where their init files are and what they hold."""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

from agent.errors import ConfigError

ENV_VAR = "ZENSWARM_PAPER_INITS"
# The published files ship inside the package (their README says where they come from).
DEFAULT_DIR = Path(__file__).resolve().parent / "data" / "paper_inits"
_NAME = re.compile(r"Testsegregate(3D)?_initPos_Agent(\d+)_GR(\d+)_CR(\d+)_Samples(\d+)\.npy")


@dataclass(frozen=True)
class PaperConfig:
    """One published init file: dimension, robots N, groups W, radius CR it was drawn for."""

    path: Path
    dim: int
    n_robots: int
    n_groups: int
    radius_m: float
    samples: int

    @property
    def label(self) -> str:
        return f"{self.dim}D ({self.n_robots},{self.n_groups}) R={self.radius_m:g}"


def inits_dir(path: str | Path | None = None) -> Path:
    """The folder of init files: `path`, else $ZENSWARM_PAPER_INITS, else the shipped ones."""
    folder = Path(path or os.environ.get(ENV_VAR) or DEFAULT_DIR)
    if not folder.is_dir():
        raise ConfigError(f"paper inits: no folder {str(folder)!r}; pass its path or set {ENV_VAR}")
    return folder


def configs(folder: str | Path | None = None) -> list[PaperConfig]:
    """Every recognised init file in the folder, sorted by dimension, N, W and R."""
    found = []
    for p in inits_dir(folder).glob("*.npy"):
        m = _NAME.fullmatch(p.name)
        if m:
            three, n, w, cr, s = m.groups()
            found.append(PaperConfig(p, 3 if three else 2, int(n), int(w), float(cr), int(s)))
    return sorted(found, key=lambda c: (c.dim, c.n_robots, c.n_groups, c.radius_m))
