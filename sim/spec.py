"""The run spec: one JSON file the launcher writes and every process of a run reads."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from agent.errors import ConfigError
from sim.scenario import Scenario, draw_initial_positions, load_initial_positions

SPEC_SCHEMA = 1


@dataclass(frozen=True)
class RunSpec:
    scenario: Scenario
    ticks: int
    policy: str
    swarm: str = "default"
    seed: int = 0
    inits: str | None = None
    trial: int = 0  # which sample of the inits file
    wait_s: float = 5.0  # lockstep deadline per message round

    def initial_positions(self) -> np.ndarray:
        """(N, D) initial positions of this run."""
        if self.inits:
            return load_initial_positions(self.inits, self.scenario, self.trial + 1)[self.trial]
        return draw_initial_positions(self.scenario, 1, self.seed)[0]

    def save(self, path: Path) -> Path:
        doc = asdict(self)
        doc["scenario"]["task"] = self.scenario.task.value
        path.write_text(json.dumps({"schema": SPEC_SCHEMA, **doc}, indent=1))
        return path

    @classmethod
    def load(cls, path: Path) -> RunSpec:
        try:
            doc = json.loads(Path(path).read_text())
        except (OSError, ValueError) as exc:
            raise ConfigError(f"spec: cannot read {str(path)!r} ({exc})") from None
        if doc.pop("schema", None) != SPEC_SCHEMA:
            raise ConfigError(f"spec: {str(path)!r} is not a schema {SPEC_SCHEMA} run spec")
        sc = doc.pop("scenario")
        if sc.get("goal") is not None:
            sc["goal"] = tuple(sc["goal"])
        return cls(scenario=Scenario(**sc), **doc)
