"""DAgger training of the readout policy (SPEC f), closed-loop validation and export.

Each round rolls out `parallel` episodes at once. Each episode draws β (per episode, as the
authors' code does): with probability β the expert drives it, otherwise the learner drives it.
The expert relabels every visited state either way. The last `buffer_episodes` episodes form
the replay buffer; `updates_per_episode` Adam steps per episode follow. Checkpoints are chosen
by closed-loop success on held-out test configurations, not by imitation loss.
"""

from __future__ import annotations

import copy
import json
import time
import warnings
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from agent import policy as policy_mod
from agent.features import FEATURE_VERSION, own_velocity
from agent.features import n_features as feature_count
from sim import controllers
from sim.dynamics import model
from sim.gnn import BatchObserver, GNNController
from sim.recipes import (  # noqa: F401 (the recipes are sim.train's too)
    CURRICULA,
    QUICK,
    RECIPES,
    Setting,
    TrainConfig,
    ValConfig,
)
from sim.rollout import rollout, segregated_state
from sim.scenario import Scenario, Task, draw_initial_positions
from sim.validator import Validator, background_workers


def build_model(cfg: TrainConfig):
    """The untrained readout network a configuration describes."""
    return policy_mod.build(
        cfg.dim,
        cfg.exchanges,
        architecture=cfg.architecture,
        hidden=cfg.hidden,
        group_relay=cfg.group_relay,
        setting_inputs=cfg.setting_inputs,
        odd=cfg.odd,
    )


def trained_range(cfg: TrainConfig) -> dict:
    """The range of each setting value over the training mixture, {name: [lo, hi]}."""
    return {
        name: [
            min(getattr(s, name) for s in cfg.settings),
            max(getattr(s, name) for s in cfg.settings),
        ]
        for name in policy_mod.SETTING_INPUTS
    }


def manifest_for(cfg: TrainConfig, metrics: dict) -> policy_mod.Manifest:
    return policy_mod.Manifest(
        feature_version=FEATURE_VERSION,
        dim=cfg.dim,
        exchanges=cfg.exchanges,
        n_features=feature_count(cfg.dim),
        exchange=cfg.exchange,
        architecture=cfg.architecture,
        group_relay=cfg.group_relay,
        a_max=1.0,
        training=json.loads(json.dumps(asdict(cfg))),
        data_hash=policy_mod.settings_hash(cfg.data_settings()),
        metrics=metrics,
        setting_inputs=cfg.setting_inputs,
        trained_range=trained_range(cfg),
        odd=cfg.odd,
    )


# A "moving" start gives each trial a common drift of up to this speed in a random direction and
# each robot its own velocity of up to a quarter of it [m/s]: the states of a swarm handed over
# while it moves, and of the flocks and lone robots a learner can leave behind, which the
# expert's damping stops and a start at rest never shows.
MOVING_START_MPS = 2.0


def initial_state(
    sc: Scenario, start: str, trials: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Positions and velocities (B, N, D) of a start (recipes.STARTS): drawn at rest, the
    expert's segregated state at rest, or drawn and moving."""
    pos = draw_initial_positions(sc, trials, seed=seed)
    vel = np.zeros_like(pos)
    if start == "segregated":
        pos = segregated_state(pos, sc.n_groups)
    elif start == "moving":
        rng = np.random.default_rng(seed)
        drift = _in_ball(rng, (trials, 1, sc.dim), MOVING_START_MPS)
        vel = drift + _in_ball(rng, pos.shape, MOVING_START_MPS / 4)
    return pos, vel


def _in_ball(rng: np.random.Generator, shape: tuple, radius: float) -> np.ndarray:
    """Points uniform in a ball of this radius, shape (..., D)."""
    x = rng.normal(size=shape)
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    return x * radius * rng.uniform(size=shape[:-1] + (1,)) ** (1.0 / shape[-1])


def collect(
    cfg: TrainConfig,
    sc: Scenario,
    learner: policy_mod.Policy | None,
    expert_driven: np.ndarray,
    seed: int,
    with_goal: bool = True,
    start: str = "random",
) -> tuple[np.ndarray, np.ndarray]:
    """Roll out one round of episodes; returns (inputs, u*) samples, shapes (S, I) and (S, D),
    at most cfg.max_samples_per_round of them, drawn uniformly. With setting inputs a sample's
    inputs end with the scenario's setting."""
    rng = np.random.default_rng(seed)
    b = len(expert_driven)
    pos, vel = initial_state(sc, start, b, seed)
    goal = rng.uniform(-1, 1, size=(b, cfg.dim)) if with_goal else None
    observe = BatchObserver(sc, cfg.exchanges, cfg.exchange, cfg.group_relay, goal)
    n_in = policy_mod.n_inputs(cfg.dim, cfg.exchanges, cfg.group_relay)
    setting = policy_mod.Setting.of(sc)
    if learner is not None:
        learner = learner.at(setting)
    extra = len(policy_mod.SETTING_INPUTS) if cfg.setting_inputs else 0
    zs = np.empty((cfg.episode_steps, b, sc.n_robots, n_in + extra), dtype=np.float32)
    if extra:
        zs[..., n_in:] = setting.values()
    us = np.empty((cfg.episode_steps, b, sc.n_robots, cfg.dim), dtype=np.float32)
    dynamics = model(sc.dynamics)
    params = dynamics.params(sc)
    state = dynamics.initial(pos, vel, params)
    pull = controllers.goal_pull

    def expert(vel):
        u = controllers.potential_control(pos, vel, sc, None)
        if goal is not None:
            u += pull(pos, goal, sc.alpha, sc.a_max)
        return np.clip(u, -sc.a_max, sc.a_max)

    moving = None
    if cfg.galilean:  # the same swarm, moving as a whole at a common velocity drift
        drift = _in_ball(rng, (b, 1, cfg.dim), GALILEAN_SPEED_MPS)
        observe_moving = BatchObserver(sc, cfg.exchanges, cfg.exchange, cfg.group_relay, goal)
        moving = (np.empty_like(zs), np.empty_like(us))
    for t in range(cfg.episode_steps):
        u_star = expert(vel)
        z = observe(pos, vel)
        zs[t, ..., :n_in], us[t] = z, u_star
        if moving is not None:
            moving[0][t, ..., :n_in] = observe_moving(pos, vel + drift)
            moving[1][t] = expert(vel + drift)
        u = u_star
        if learner is not None and not expert_driven.all():
            u = np.where(expert_driven[:, None, None], u_star, learner.act(z))
        state = dynamics.step(state, u, params, sc.dt_s)
        pos, vel = dynamics.observe(state)
    zs, us = zs.reshape(-1, n_in + extra), us.reshape(-1, cfg.dim)
    if len(zs) > cfg.max_samples_per_round:
        keep = rng.choice(len(zs), cfg.max_samples_per_round, replace=False)
        zs, us = zs[keep], us[keep]
    if moving is not None:
        mz, mu = moving[0].reshape(-1, n_in + extra), moving[1].reshape(-1, cfg.dim)
        keep = rng.choice(len(mz), min(len(mz), int(cfg.galilean * len(zs))), replace=False)
        zs, us = np.concatenate([zs, mz[keep]]), np.concatenate([us, mu[keep]])
    if cfg.lone_samples:
        lone_z, lone_u = lone_robots(cfg, sc, int(cfg.lone_samples * len(zs)), rng)
        if extra:
            lone_z[:, n_in:] = setting.values()
        zs, us = np.concatenate([zs, lone_z]), np.concatenate([us, lone_u])
    return zs, us


# A round's moving copy of its swarm drifts at a common velocity of up to this speed [m/s].
GALILEAN_SPEED_MPS = 2.0

# Lone robots' own velocities are drawn up to this speed [m/s].
LONE_SPEED_MPS = 2.0


def lone_robots(
    cfg: TrainConfig, sc: Scenario, count: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Samples of robots that hear nobody: every input zero but the own velocity f6, drawn in a
    ball of LONE_SPEED_MPS, and as target the part of the expert such a robot can compute, the
    local controller's damping −v_i (clipped). Rollouts seldom leave a robot alone, and a
    policy never shown one answers its zero inputs with whatever its biases give: it drives off
    (benchmarks/aggregation_drift.py)."""
    n_in = policy_mod.n_inputs(cfg.dim, cfg.exchanges, cfg.group_relay)
    extra = len(policy_mod.SETTING_INPUTS) if cfg.setting_inputs else 0
    z = np.zeros((count, n_in + extra), dtype=np.float32)
    v = _in_ball(rng, (count, cfg.dim), LONE_SPEED_MPS)
    z[:, own_velocity(cfg.dim)] = v
    return z, np.clip(-v, -sc.a_max, sc.a_max).astype(np.float32)


def censored_mse(a_max: float):
    """The squared error against the expert's clipped answers, taken as what they are: a label
    at the clip bound says "a_max or beyond", so an output beyond it in the same direction costs
    nothing. Plain MSE pulls such outputs back to the bound, which teaches the policy a flatter
    answer than the expert's wherever forces saturate: a fraction of its −v_i damping."""

    def loss(raw: torch.Tensor, label: torch.Tensor) -> torch.Tensor:
        at_top, at_bottom = label >= a_max - 1e-6, label <= -a_max + 1e-6
        err = raw - label
        err = torch.where(at_top, torch.clamp(err, max=0.0), err)
        err = torch.where(at_bottom, torch.clamp(err, min=0.0), err)
        return (err * err).mean()

    return loss


def input_scale(z: np.ndarray) -> np.ndarray:
    """A fixed per-input divisor: the 90th percentile of |z| (1 where an input is always 0)."""
    q = np.percentile(np.abs(z), 90, axis=0)
    return np.where(q > 1e-9, q, 1.0)


def validation_name(v: ValConfig) -> str:
    """A validation's key in the metrics: "N_W", then R and the distances where they are not
    the test settings' (12 m, 5/10 m)."""
    name = f"{v.n_robots}_{v.n_groups}"
    if v.radius_m != 12.0:
        name += f"_R{v.radius_m:g}"
    if (v.d_same_m, v.d_diff_m) != (5.0, 10.0):
        name += f"_d{v.d_same_m:g}-{v.d_diff_m:g}"
    if v.start != "random":
        name += f"_{v.start}"
    return name


def validate(cfg: TrainConfig, pol: policy_mod.Policy, seed: int = 10_000) -> dict:
    """Closed-loop success of the policy on each validation configuration (held-out seeds)."""
    out = {}
    for v in cfg.validation:
        sc = cfg.scenario_of(v)
        pos0, vel0 = initial_state(sc, v.start, v.trials, seed + v.n_robots)
        with warnings.catch_warnings():  # validating away from the training range is the point
            warnings.simplefilter("ignore", policy_mod.SettingWarning)
            controller = GNNController(pol, sc)
        run = rollout(sc, controller, pos0, v.steps, every=20, vel0=vel0)
        sts = run.steps_to_success()
        ok = sts >= 0
        if sc.task is Task.AGGREGATION:
            ok &= ~dispersed(run, sc, pos0, vel0, v.steps)
            sts = np.where(ok, sts, -1)
        out[validation_name(v)] = {
            "success_rate": float(ok.mean()),
            "median_steps": float(np.median(sts[ok])) if ok.any() else None,
        }
    return out


# Aggregation "holds together" while each final r_avg stays within this factor of the
# expert's from the same start (r_avgAA > r_avgAB alone is also met by a swarm flying apart).
DISPERSAL_FACTOR = 2.0


def dispersed(run, sc: Scenario, pos0: np.ndarray, vel0: np.ndarray, steps: int) -> np.ndarray:
    """Per trial, whether a run ended with an r_avg beyond DISPERSAL_FACTOR times the
    expert's from the same start."""
    expert = rollout(
        sc, lambda p, v: controllers.expert(p, v, sc), pos0, steps, every=steps, vel0=vel0
    )
    return np.any(
        [
            run.metrics[k][-1] > DISPERSAL_FACTOR * expert.metrics[k][-1]
            for k in ("r_avg_same", "r_avg_diff")
        ],
        axis=0,
    )


def score(metrics: dict) -> tuple[float, float]:
    """Higher is better: mean success over validation configs, then fewer steps."""
    rates = [m["success_rate"] for m in metrics.values()]
    steps = [m["median_steps"] or 1e9 for m in metrics.values()]
    return float(np.mean(rates)), -float(np.mean(steps))


def _start_from(model, cfg: TrainConfig) -> None:
    """Load the weights and input scale of the policy file cfg.init_from into model."""
    from agent.errors import ConfigError

    start = policy_mod.load(cfg.init_from, dim=cfg.dim)
    m = start.manifest
    if (m.group_relay, m.setting_inputs, m.architecture) != (
        cfg.group_relay,
        cfg.setting_inputs,
        cfg.architecture,
    ) or (m.odd and not cfg.odd):
        raise ConfigError(f"train: init_from {cfg.init_from!r} is another architecture")
    try:
        weights = {k: v.double() for k, v in start.module.state_dict().items()}
        if not start.manifest.odd:  # this stage's symmetry (or none) on the started weights
            weights["parity"] = model.parity
        model.load_state_dict(weights)
    except RuntimeError as exc:
        raise ConfigError(f"train: init_from {cfg.init_from!r} does not fit ({exc})") from None
    if cfg.damping_prior:
        add_damping(model, cfg.dim, cfg.damping_prior)


def add_damping(model, dim: int, kappa: float) -> None:
    """Add −κ·v_i to the model's linear path and freeze those weights: the policy brakes a
    robot's own velocity v_i (the f6 block of z^(0)) as the expert's −v_i term does.

    Imitation alone teaches it a fraction of that term: DAgger's rollouts, half the expert's,
    seldom visit a swarm that translates as a whole, so the shipped policies answer a common
    velocity of 1 m/s with −0.17 m/s² where the expert answers −1, and a segregated swarm
    never comes to rest (benchmarks/swarm_rest.py)."""
    own = own_velocity(dim)
    idx = torch.arange(own.start, own.stop)
    weight = model.linear.weight
    with torch.no_grad():
        weight[torch.arange(dim), idx] -= kappa * model.in_scale[idx]
    _hold(weight, (torch.arange(dim), idx))


def _hold(weight: torch.Tensor, where) -> None:
    """Keep a weight's entries at `where` (an index) as they are while the rest trains: their
    gradient is zeroed. A weight that does not train ("mlp": the linear path) needs nothing."""
    if weight.requires_grad:
        mask = torch.ones_like(weight)
        mask[where] = 0.0
        weight.register_hook(lambda grad: grad * mask)


def velocity_columns(dim: int, exchanges: int) -> torch.Tensor:
    """The inputs that carry absolute velocities: the f6 block (v_i, and the neighbours' v_j
    summed over each hop) of every block z^(0..K)."""
    own, f = own_velocity(dim), feature_count(dim)
    return torch.tensor(
        [k * f + c for k in range(exchanges + 1) for c in range(own.start, own.stop)]
    )


def fix_expert_damping(model, dim: int, exchanges: int) -> None:
    """Give the policy the expert's own answer to velocity and no other: the hidden layer
    blind to every absolute velocity (velocity_columns, weights zero and frozen) and the
    linear path's answer exactly −v_i. What the network learns then depends on relative
    states alone, as the expert's forces do, so it cannot learn to answer a swarm that moves
    as a whole with anything but the expert's braking (docs/training.md, "A swarm that does
    not stop"). Idempotent: called again once the input scale is set."""
    cols = velocity_columns(dim, exchanges)
    own = torch.arange(own_velocity(dim).start, own_velocity(dim).stop)
    with torch.no_grad():
        model.hidden.weight[:, cols] = 0.0
        model.linear.weight[:, cols] = 0.0
        model.linear.weight[torch.arange(dim), own] = -model.in_scale[own]
    if not getattr(model, "_blind_to_velocity", False):
        for weight in (model.hidden.weight, model.linear.weight):
            _hold(weight, (slice(None), cols))
        model._blind_to_velocity = True


def _comparable(config: dict) -> dict:
    """A run may be resumed with more episodes; any other change is another run."""
    return {k: v for k, v in config.items() if k != "episodes"}


def train(
    cfg: TrainConfig,
    out_dir: Path,
    resume: bool = False,
    progress: bool = True,
    validation_workers: int | None = None,
) -> Path:
    """Run DAgger, keep the best validated checkpoint, export it to out_dir/policy.pt.
    Validations run in a child process beside the training where a second core is free and
    they are long enough to be worth one (`validation_workers` None:
    sim.validator.background_workers; 0: in line, 1: beside); either way the run's result is
    the same."""
    out_dir.mkdir(parents=True, exist_ok=True)
    # The network is tiny: a second thread only adds synchronization to each Adam step.
    torch.set_num_threads(1)
    torch.manual_seed(cfg.seed)
    model = build_model(cfg)
    trainable = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.Adam(trainable, lr=cfg.lr, betas=(0.9, 0.999))
    rng = np.random.default_rng(cfg.seed)
    if cfg.episodes == 0 and cfg.init_from is None:
        from agent.errors import ConfigError

        raise ConfigError("train: a stage of 0 episodes edits a policy: give it init_from")
    if cfg.init_from is not None:
        _start_from(model, cfg)
    if cfg.expert_damping:
        fix_expert_damping(model, cfg.dim, cfg.exchanges)
    if validation_workers is None:
        validation_workers = background_workers(cfg)
    validator = Validator(cfg, validation_workers)
    try:
        return _train(cfg, out_dir, model, opt, rng, validator, resume, progress)
    finally:
        validator.close()


def _train(cfg, out_dir, model, opt, rng, validator: Validator, resume, progress) -> Path:
    episode, beta, round_index, earlier_s = 0, cfg.start_beta, 0, 0.0
    best: dict = {"score": None, "state": None, "metrics": None, "episode": 0}
    history: list[dict] = []
    ckpt = out_dir / "checkpoint.pt"
    if resume and ckpt.is_file():
        saved = torch.load(ckpt, weights_only=False)
        if _comparable(saved["config"]) != _comparable(asdict(cfg)):
            from agent.errors import ConfigError

            raise ConfigError(f"train: {ckpt} was made with another configuration")
        model.load_state_dict(saved["model"])
        opt.load_state_dict(saved["optimizer"])
        episode, beta, best, history = (
            saved["episode"],
            saved["beta"],
            saved["best"],
            saved["history"],
        )
        rng.bit_generator.state = saved["rng"]
        round_index = saved.get("round", 0)  # the mixture carries on where it stopped
        earlier_s = saved.get("wall_s", 0.0)  # training time before the resume
        for at, state in saved.get("unvalidated", []):  # still running when it was saved
            validator.submit(at, state)
    entries = {e["episode"]: e for e in history}

    def take(results) -> bool:
        """Each finished validation into its history entry and the best checkpoint."""
        nonlocal best
        for at, state, metrics in results:
            entries[at]["validation"] = metrics
            s = score(metrics)
            if best["score"] is None or s > tuple(best["score"]):
                best = {"score": list(s), "state": state, "metrics": metrics, "episode": at}
            val = " ".join(f"{k}:{m['success_rate']:.0%}" for k, m in metrics.items())
            bar.set_postfix(val=val, refresh=False)
            tqdm.write(f"episode {at}: validation {val}, loss {entries[at]['loss']:.4f}")
        return bool(results)

    def save() -> None:
        torch.save(
            {
                "config": asdict(cfg),
                "model": model.state_dict(),
                "optimizer": opt.state_dict(),
                "episode": episode,
                "beta": beta,
                "best": best,
                "history": history,
                "unvalidated": validator.unfinished(),
                "rng": rng.bit_generator.state,
                "round": round_index,
                "wall_s": earlier_s + time.perf_counter() - started,
            },
            ckpt,
        )

    buffer: list[tuple[np.ndarray, np.ndarray]] = []
    # The buffer keeps the latest rounds of every setting: with only the last round, a mixture
    # forgets the other settings each round (validation followed whichever ran last).
    rounds_in_buffer = max(1, cfg.buffer_episodes // cfg.parallel) * len(cfg.settings)
    loss_fn = censored_mse(model.a_max) if cfg.censored_loss else torch.nn.MSELoss()
    started = time.perf_counter()
    bar = tqdm(total=cfg.episodes, initial=episode, desc="dagger", unit="ep", disable=not progress)
    while episode < cfg.episodes:
        n = min(cfg.parallel, cfg.episodes - episode)
        betas = []
        for _ in range(n):  # β decays per episode, floored
            beta = max(beta * cfg.beta_decay, cfg.beta_floor)
            betas.append(beta)
        expert_driven = rng.random(n) < np.array(betas)
        learner = policy_mod.from_module(model, manifest_for(cfg, {}))
        sc = cfg.scenario(round_index)
        seed = int(rng.integers(2**31))
        setting = cfg.setting(round_index)
        z, u = collect(cfg, sc, learner, expert_driven, seed, setting.goal, setting.start)
        if cfg.scale_inputs and round_index == 0 and episode == 0 and cfg.init_from is None:
            scale = input_scale(z)
            if cfg.setting_inputs:  # each setting value in units of its largest in training
                scale[-len(policy_mod.SETTING_INPUTS) :] = [
                    hi for _, hi in trained_range(cfg).values()
                ]
            model.in_scale.copy_(torch.from_numpy(scale))
            if cfg.expert_damping:
                fix_expert_damping(model, cfg.dim, cfg.exchanges)
        round_index += 1
        buffer = [*buffer, (z, u)][-rounds_in_buffer:]
        zb = torch.from_numpy(np.concatenate([b[0] for b in buffer])).double()
        ub = torch.from_numpy(np.concatenate([b[1] for b in buffer])).double()
        model.train()
        losses = []
        for _ in range(n * cfg.updates_per_episode):
            idx = torch.from_numpy(rng.integers(0, len(zb), cfg.batch_size))
            loss = loss_fn(model.raw(zb[idx]), ub[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(loss.item())
        episode += n
        bar.update(n)
        entry = {
            "episode": episode,
            "beta": beta,
            "setting": f"{sc.n_robots}/{sc.n_groups} R={sc.radius_m:g}",
            "loss": float(np.mean(losses[-100:])),
        }
        history.append(entry)
        entries[episode] = entry
        if episode % cfg.validate_every < n or episode >= cfg.episodes:
            validator.submit(episode, model.state_dict())
            take(validator.done(keep_pending=1))
            save()
    if take(validator.done()):
        save()  # with the last validation in it
    bar.close()
    wall_s = earlier_s + time.perf_counter() - started  # over all resumed parts
    if best["state"] is None:  # no episode (a stage that only edits its start): validate that
        metrics = validate(cfg, policy_mod.from_module(model, manifest_for(cfg, {})))
        best = {"state": copy.deepcopy(model.state_dict()), "metrics": metrics, "episode": 0}
    model.load_state_dict(best["state"])
    metrics = {"validation": best["metrics"], "best_episode": best["episode"], "wall_s": wall_s}
    path = policy_mod.export(model, manifest_for(cfg, metrics), out_dir / "policy.pt")
    (out_dir / "history.json").write_text(json.dumps(history, indent=1))
    return path


def export_checkpoint(out_dir: Path) -> Path:
    """Export the best validated state of a (possibly unfinished) run to out_dir/policy.pt."""
    from agent.errors import ConfigError

    ckpt = out_dir / "checkpoint.pt"
    if not ckpt.is_file():
        raise ConfigError(f"train: no checkpoint in {str(out_dir)!r}")
    saved = torch.load(ckpt, weights_only=False)
    best = saved["best"]
    if best["state"] is None:
        raise ConfigError(f"train: {str(ckpt)!r} has no validated state yet")
    doc = dict(saved["config"])
    doc["settings"] = tuple(Setting(**x) for x in doc["settings"])
    doc["validation"] = tuple(ValConfig(**x) for x in doc["validation"])
    cfg = TrainConfig(**doc)
    model = build_model(cfg)
    model.load_state_dict(best["state"])
    metrics = {
        "validation": best["metrics"],
        "best_episode": best["episode"],
        "exported_at_episode": saved["episode"],
    }
    return policy_mod.export(model, manifest_for(cfg, metrics), out_dir / "policy.pt")
