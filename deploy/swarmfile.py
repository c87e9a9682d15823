"""Swarm files: a TOML description of one run (robots, groups, task, parameters, clock, radio,
mocap, faults), with a schema version. `zenswarm launch --config FILE` runs one.

    schema = 1
    [swarm]   name, robots, groups, dim, task, seed, inits, trial
    [params]  d_same_m, d_diff_m, radius_m
    [policy]  file                      (default: the shipped policy of the dimension)
    [clock]   mode ("lockstep" | "realtime"), ticks, wait_s, rate_hz (realtime; dt = 1/rate),
              rt_priority (SCHED_FIFO for every process of the run, 1..98; 0: off)
    [radio]   mode ("radio" | "direct"), delay_ticks or delay_ms, loss, seed, max_peer_age_ticks
    [mocap]   noise_m, estimator ("measured" | "kalman")
    [network] mode ("hubs" | "router": how the launcher links the processes; default hubs with
              the radio, router in direct mode)
    [security] key_file                (the swarm key for message authentication; a path)
    [[faults]] kind, at_tick, robots

Every key is optional except swarm.robots (or swarm.inits). An unknown section or key, a value
of the wrong type or a missing file is refused with one line naming it.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from agent.errors import ConfigError

SWARM_SCHEMA = 1
_NUMBER = (int, float)
# What a field's types are called in the error (in TOML's words).
_TOML_TYPES = {(int,): "an integer", _NUMBER: "a number", (str,): "a string"}
# section -> key -> accepted types
FIELDS: dict[str, dict[str, tuple]] = {
    "swarm": {
        "name": (str,),
        "robots": (int,),
        "groups": (int,),
        "dim": (int,),
        "task": (str,),
        "seed": (int,),
        "inits": (str,),
        "trial": (int,),
    },
    "params": {"d_same_m": _NUMBER, "d_diff_m": _NUMBER, "radius_m": _NUMBER},
    "policy": {"file": (str,)},
    "clock": {
        "mode": (str,),
        "ticks": (int,),
        "wait_s": _NUMBER,
        "rate_hz": _NUMBER,
        "rt_priority": (int,),
    },
    "radio": {
        "mode": (str,),
        "delay_ticks": (int,),
        "delay_ms": _NUMBER,
        "loss": _NUMBER,
        "seed": (int,),
        "max_peer_age_ticks": (int,),
    },
    "mocap": {"noise_m": _NUMBER, "estimator": (str,)},
    "security": {"key_file": (str,)},
    "network": {"mode": (str,)},
}
CLOCK_MODES = ("lockstep", "realtime")


def _check(doc: dict, where: str) -> None:
    for section, body in doc.items():
        if section in ("schema", "faults"):
            continue
        if section not in FIELDS:
            raise ConfigError(f"{where}: unknown section [{section}]")
        if not isinstance(body, dict):
            raise ConfigError(f"{where}: {section} must be a table")
        for key, value in body.items():
            types = FIELDS[section].get(key)
            if types is None:
                raise ConfigError(f"{where}: unknown key {section}.{key}")
            if isinstance(value, bool) or not isinstance(value, types):
                what = _TOML_TYPES[types]
                raise ConfigError(f"{where}: {section}.{key} = {value!r} must be {what}")


def load_spec(path: Path):
    """The RunSpec a swarm file describes."""
    from agent import policy as policy_mod
    from sim.scenario import DEFAULT_DISTANCES_M, Scenario, Task, infer_shape_from_file
    from sim.spec import RunSpec

    path = Path(path)
    where = f"swarm file {str(path)!r}"
    try:
        doc: dict[str, Any] = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{where}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{where}: cannot read it ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{where}: not TOML ({exc})") from None
    if doc.get("schema") != SWARM_SCHEMA:
        raise ConfigError(f"{where}: schema = {doc.get('schema')!r}, expected {SWARM_SCHEMA}")
    _check(doc, where)
    swarm, params = doc.get("swarm", {}), doc.get("params", {})
    clock, radio, mocap = doc.get("clock", {}), doc.get("radio", {}), doc.get("mocap", {})
    if clock.get("mode", "lockstep") not in CLOCK_MODES:
        raise ConfigError(f"{where}: clock.mode = {clock['mode']!r} (choose from {CLOCK_MODES})")
    try:
        task = Task(swarm.get("task", "segregation"))
    except ValueError:
        raise ConfigError(f"{where}: swarm.task = {swarm['task']!r} is not a task") from None
    dim = swarm.get("dim", 2)
    inits = swarm.get("inits")
    n_robots = swarm.get("robots")
    if inits is not None:
        inits_path = Path(inits) if Path(inits).is_absolute() else path.parent / inits
        inits = str(inits_path)
        _, _, file_n = infer_shape_from_file(inits_path)
        if n_robots is not None and n_robots != file_n:
            raise ConfigError(f"{where}: swarm.robots = {n_robots} but {inits!r} holds {file_n}")
        n_robots = file_n
    if n_robots is None:
        raise ConfigError(f"{where}: swarm.robots is missing")
    d_same, d_diff = DEFAULT_DISTANCES_M[task]
    rate_hz = float(clock.get("rate_hz", 20.0))
    realtime = clock.get("mode", "lockstep") == "realtime"
    if not 0 < rate_hz <= 1000:
        raise ConfigError(f"{where}: clock.rate_hz = {rate_hz!r} must lie in (0, 1000]")
    scenario = Scenario(
        n_robots=n_robots,
        dt_s=1.0 / rate_hz if realtime else 0.05,
        n_groups=swarm.get("groups", 5),
        dim=dim,
        task=task,
        d_same_m=float(params.get("d_same_m", d_same)),
        d_diff_m=float(params.get("d_diff_m", d_diff)),
        radius_m=float(params.get("radius_m", 12.0)),
    )
    policy_file = doc.get("policy", {}).get("file")
    if policy_file is not None and not Path(policy_file).is_absolute():
        policy_file = str(path.parent / policy_file)
    policy_file = policy_file or str(policy_mod.shipped_path(dim))
    policy_mod.load(policy_file, dim=dim)  # refuse a bad policy before anything starts
    faults = doc.get("faults", [])
    if not isinstance(faults, list):
        raise ConfigError(f"{where}: faults must be an array of tables ([[faults]])")
    return RunSpec(
        scenario,
        clock.get("ticks", 1000),
        policy_file,
        swarm=swarm.get("name", "default"),
        seed=swarm.get("seed", 0),
        inits=inits,
        trial=swarm.get("trial", 0),
        wait_s=float(clock.get("wait_s", 5.0)),
        faults=tuple(faults),
        radio=radio.get("mode", "radio"),
        radio_delay_ticks=radio.get("delay_ticks", 0),
        radio_delay_ms=float(radio.get("delay_ms", 0.0)),
        radio_loss=float(radio.get("loss", 0.0)),
        radio_seed=radio.get("seed", 0),
        max_peer_age_ticks=radio.get("max_peer_age_ticks", 3),
        estimator=mocap.get("estimator", "measured"),
        mocap_noise_m=float(mocap.get("noise_m", 0.0)),
        clock=clock.get("mode", "lockstep"),
        rate_hz=rate_hz,
        key_file=_relative(doc.get("security", {}).get("key_file"), path),
        rt_priority=clock.get("rt_priority", 0),
        network=doc.get("network", {}).get("mode"),
    )


def _relative(name: str | None, swarm_file: Path) -> str | None:
    """A path named in a swarm file, taken relative to the file."""
    if name is None or Path(name).is_absolute():
        return name
    return str(swarm_file.parent / name)
