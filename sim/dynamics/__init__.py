"""Robot dynamics models, one module each, collected in MODELS.

Every simulation path (the in-process rollout, the sim server, the trainer) steps its robots
through a model of this registry, chosen by `Scenario.dynamics`. A model module declares:

    Params                                  its physical constants (a frozen dataclass)
    State                                   its state, arrays whose first axes are (B, N)
    params(scenario) -> Params              the constants a scenario asks for (ConfigError
                                            naming the field where it asks for a wrong one)
    initial(pos, vel, params) -> State      robots at positions (B, N, D) [m], at rest (vel None)
                                            or at vel
    observe(state) -> (pos, vel)            what the swarm sees of it (B, N, D): the point the
                                            policy controls [m] and its velocity [m/s]
    step(state, action, params, dt_s) -> State
                                            one control period under the policy's action, an
                                            acceleration (B, N, D) [m/s²] of the observed point
    brake(state, params, dt_s) -> action    what a robot does whose command is missing (its
                                            firmware watchdog), as an action for `step`; NaN
                                            rows where the firmware keeps its last command

and optionally

    heading(state) -> (B, N)                where each robot faces [rad], for the snapshots
    envelope(state) -> {name: (B,)}         per-trial safety figures of the run so far

Adding a model is one module and one entry here (a test keeps the two in step).
"""

from __future__ import annotations

from types import ModuleType

from agent.errors import ConfigError
from sim.dynamics import point_mass, quadrotor, unicycle

MODELS: dict[str, ModuleType] = {
    "point_mass": point_mass,
    "unicycle": unicycle,
    "quadrotor": quadrotor,
}


def model(name: str) -> ModuleType:
    """The model module registered as `name`, or an error naming the choices."""
    try:
        return MODELS[name]
    except (KeyError, TypeError):
        raise ConfigError(
            f"dynamics: {name!r} is not a model (choose from {', '.join(MODELS)})"
        ) from None
