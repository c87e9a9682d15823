"""The run spec: one JSON file the launcher writes and every process of a run reads."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from agent.errors import ConfigError
from sim.scenario import Scenario, draw_initial_positions, load_initial_positions

SPEC_SCHEMA = 1
FAULT_KINDS = ("kill",)  # issue 5 adds the rest of the taxonomy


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
    # Fault plan: e.g. ({"kind": "kill", "at_tick": 50, "robots": [2]},). A killed agent
    # crashes at that tick (no clean shutdown); its robot brakes, the others carry on.
    faults: tuple = ()

    def __post_init__(self) -> None:
        for i, fault in enumerate(self.faults):
            where = f"faults[{i}]"
            if not isinstance(fault, dict) or fault.get("kind") not in FAULT_KINDS:
                raise ConfigError(f"{where}: kind must be one of {FAULT_KINDS}, got {fault!r}")
            tick = fault.get("at_tick")
            if not isinstance(tick, int) or isinstance(tick, bool) or tick < 0:
                raise ConfigError(f"{where}: at_tick {tick!r} must be a tick number")
            robots = fault.get("robots")
            n = self.scenario.n_robots
            if not isinstance(robots, list) or not all(
                isinstance(r, int) and 0 <= r < n for r in robots
            ):
                raise ConfigError(f"{where}: robots {robots!r} must be ids in 0..{n - 1}")

    def kill_tick(self, robot: int) -> int | None:
        """The tick at which this robot's agent is killed by the fault plan, if any."""
        ticks = [f["at_tick"] for f in self.faults if f["kind"] == "kill" and robot in f["robots"]]
        return min(ticks) if ticks else None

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
        doc["faults"] = tuple(doc.get("faults", ()))
        return cls(scenario=Scenario(**sc), **doc)
