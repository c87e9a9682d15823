"""What a training run is made of: the settings it trains on (`Setting`), the held-out
closed-loop checks it validates on (`ValConfig`) and the whole run's configuration
(`TrainConfig`). sim.recipes names the runs docs/training.md measures; sim.train runs them."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from agent.features import DEFAULT_EXCHANGES
from sim.scenario import Scenario, Task

STARTS = ("random", "segregated", "moving")


@dataclass(frozen=True)
class ValConfig:
    """A held-out closed-loop validation configuration (test settings, seeded inits)."""

    n_robots: int
    n_groups: int
    trials: int = 10
    steps: int = 1500
    radius_m: float = 12.0
    d_same_m: float = 5.0
    d_diff_m: float = 10.0
    start: str = "random"  # or another of STARTS (sim.train.initial_state)


@dataclass(frozen=True)
class Setting:
    """One training configuration; the paper trains on (21, 3) with d = 3/5 m and R = 6 m."""

    n_robots: int = 21
    n_groups: int = 3
    d_same_m: float = 3.0
    d_diff_m: float = 5.0
    radius_m: float = 6.0
    goal: bool = True  # a random goal in [−1, 1]^D per episode (expert pull and feature f7)
    # Where episodes start (sim.train.initial_state): "random" (drawn, R-connected, at rest),
    # "segregated" (the expert's segregated state, where Table 1 starts aggregation) or
    # "moving" (drawn, with velocities). d_same_m > d_diff_m is aggregation.
    start: str = "random"


@dataclass(frozen=True)
class TrainConfig:
    dim: int = 2
    settings: tuple[Setting, ...] = (Setting(),)  # each round trains on the next one, in turn
    exchange: str = "sum"
    architecture: str = "mlp"
    hidden: int = 64  # tanh units (the paper: 64)
    group_relay: bool = False
    setting_inputs: bool = False  # the policy takes R, d_AA, d_AB as inputs (agent.policy)
    scale_inputs: bool = False  # fixed per-input scale from the first round's data
    # Per round, this fraction of its samples added as robots that hear nobody (train.lone_robots).
    lone_samples: float = 0.0
    max_samples_per_round: int = 250_000
    exchanges: int = DEFAULT_EXCHANGES
    episodes: int = 400
    episode_steps: int = 500
    parallel: int = 20
    lr: float = 5e-4
    beta_decay: float = 0.993
    beta_floor: float = 0.5
    updates_per_episode: int = 200
    batch_size: int = 500
    buffer_episodes: int = 20
    validate_every: int = 40  # episodes
    # A policy file to start from (its weights and input scale) instead of a fresh network: a
    # second stage of a curriculum. β then starts at start_beta.
    init_from: str | None = None
    start_beta: float = 1.0
    # Extra damping −κ·v_i [1/s] added to the started policy's linear path on its own velocity
    # (the f6 block of z^(0)) and kept fixed while this stage trains (sim.train._start_from).
    damping_prior: float = 0.0
    # Per round, this fraction of its samples (relative to the rest) taken from the same
    # rollouts seen as if the whole swarm drifted at a common velocity (up to
    # sim.train.GALILEAN_SPEED_MPS): the features and the expert's answer of a translating
    # swarm, which rollouts seldom visit; relative velocities and positions are unchanged.
    galilean: float = 0.0
    # The loss against clipped labels (sim.train.censored_mse) instead of plain MSE.
    censored_loss: bool = False
    # The policy's velocity term fixed to the expert's −v_i, its network blind to absolute
    # velocities (sim.train.fix_expert_damping).
    expert_damping: bool = False
    # The policy's answer flips with its inputs under point reflection (agent.policy.Readout).
    odd: bool = False
    validation: tuple[ValConfig, ...] = field(
        default_factory=lambda: (ValConfig(20, 5), ValConfig(100, 5))
    )
    seed: int = 0

    def __post_init__(self) -> None:
        from agent.errors import ConfigError

        # episodes = 0: a stage that only edits the policy it starts from (its damping prior)
        edit_only = self.episodes == 0 and self.damping_prior > 0
        for name in ("episodes", "episode_steps", "parallel", "updates_per_episode", "batch_size"):
            if name == "episodes" and edit_only:
                continue
            if getattr(self, name) < 1:
                raise ConfigError(f"train: {name} {getattr(self, name)!r} must be at least 1")
        if not 0 < self.beta_floor <= 1 or not 0 < self.beta_decay <= 1:
            raise ConfigError("train: beta_decay and beta_floor must lie in (0, 1]")
        for s in (*self.settings, *self.validation):
            if s.start not in STARTS:
                raise ConfigError(f"train: start {s.start!r} is not one of {STARTS}")

    def setting(self, round_index: int) -> Setting:
        return self.settings[round_index % len(self.settings)]

    def scenario(self, round_index: int) -> Scenario:
        return self.scenario_of(self.setting(round_index))

    def scenario_of(self, s: Setting | ValConfig) -> Scenario:
        """The scenario of a training setting or a validation configuration: aggregation
        where d_AA > d_AB."""
        return Scenario(
            s.n_robots,
            s.n_groups,
            dim=self.dim,
            task=Task.AGGREGATION if s.d_same_m > s.d_diff_m else Task.SEGREGATION,
            d_same_m=s.d_same_m,
            d_diff_m=s.d_diff_m,
            radius_m=s.radius_m,
        )

    def data_settings(self) -> dict:
        """What determines the training data (hashed into the manifest)."""
        return {
            "dim": self.dim,
            "settings": [asdict(s) for s in self.settings],
            "exchange": self.exchange,
            "exchanges": self.exchanges,
            "episode_steps": self.episode_steps,
        }
