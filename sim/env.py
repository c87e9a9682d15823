"""The batched simulator for reinforcement-learning users: a PettingZoo `ParallelEnv` (one agent
per robot) and a Gymnasium vector environment (one sub-environment per trial, the swarm as one
agent).

    from sim.env import SwarmParallelEnv
    env = SwarmParallelEnv(Scenario(20, 4))
    obs, infos = env.reset(seed=0)
    while env.agents:
        actions = {a: env.action_space(a).sample() for a in env.agents}
        obs, rewards, terminations, truncations, infos = env.step(actions)

Both step the same point-mass (or unicycle, quadrotor) model as `zenswarm sim`, with the same
information structure as the GNN: a robot's **observation** is exactly what the policy reads,
its local features and the aggregated blocks relayed one hop per step from the robots within
R (sim.gnn.BatchObserver; the layout of the policy file given, by default the shipped one of
the dimension). Its **action** is its acceleration [m/s²], each component in [−a_max, a_max]
(clipped). Its **reward** is one of:

- `"imitation"` (default): −‖a_i − a*_i‖², a*_i the centralized expert's acceleration at the
  state the action was taken in (SPEC (b)), the signal DAgger trains on. `infos[agent]
  ["expert"]` (from `reset` and every `step`) is a*_i at the observation returned with it:
  the label of that observation, and what a robot that follows the expert does next;
- `"progress"`: the decrease of the robot's share of the swarm's artificial potential over the
  step, U_i(t) − U_i(t+1) with U_i = ½ Σ_j U_ij: positive when the step moved it towards the
  task's spacing.

An episode terminates when the task succeeds (the paper's criterion, checked every `check_every`
steps, as `zenswarm sim` samples its metrics) and is truncated at `max_steps`.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from sim.controllers import clip_in_place, expert, pair_potential
from sim.dynamics import model
from sim.gnn import BatchObserver
from sim.metrics import evaluate
from sim.scenario import Scenario, draw_initial_positions

REWARDS = ("imitation", "progress")


def robot_potential(pos: np.ndarray, scenario: Scenario) -> np.ndarray:
    """(B, N) each robot's half of its pair potentials, ½ Σ_j U_ij (sim.controllers.potential
    is their sum over robots)."""
    diff = pos[:, :, None, :] - pos[:, None, :, :]
    r = np.linalg.norm(diff, axis=-1)
    n = pos.shape[1]
    np.einsum("bii->bi", r)[...] = 1.0  # no self pair (U at r = d is finite; masked below)
    u = pair_potential(r, scenario.d_matrix, scenario.alpha)
    u[:, np.arange(n), np.arange(n)] = 0.0
    return 0.5 * u.sum(axis=2)


class SwarmBatch:
    """B trials of one scenario stepped together: the state, observations and rewards both
    environments share."""

    def __init__(
        self,
        scenario: Scenario,
        trials: int = 1,
        reward: str = "imitation",
        max_steps: int = 1000,
        check_every: int = 10,
        policy_path=None,
    ):
        from agent import policy as policy_mod

        if reward not in REWARDS:
            raise ValueError(f"reward: {reward!r} (choose from {', '.join(REWARDS)})")
        if max_steps < 1 or check_every < 1:
            raise ValueError(f"max_steps {max_steps}, check_every {check_every}: must be >= 1")
        self.scenario, self.trials, self.reward = scenario, trials, reward
        self.max_steps, self.check_every = max_steps, check_every
        path = policy_path or policy_mod.shipped_path(scenario.dim)
        self.manifest = policy_mod.load(path, dim=scenario.dim).manifest
        self.dynamics = model(scenario.dynamics)
        self.params = self.dynamics.params(scenario)
        self.observer = BatchObserver(
            scenario, self.manifest.exchanges, self.manifest.exchange, self.manifest.group_relay
        )
        self.steps = np.zeros(trials, dtype=int)
        self.state = None
        self.obs = None
        self.expert_now = None  # a* at the current state (B, N, D)

    @property
    def obs_size(self) -> int:
        """I, the length of one robot's observation."""
        from agent.features import n_features, n_group_inputs

        m, d = self.manifest, self.scenario.dim
        size = (m.exchanges + 1) * n_features(d)
        return size + (n_group_inputs(d, m.exchanges) if m.group_relay else 0)

    def reset(self, seed: int | None) -> np.ndarray:
        """Every trial from new initial positions (drawn as the paper draws them, connected
        within R), at rest; returns the observations (B, N, I)."""
        rng = np.random.default_rng(seed)
        pos0 = draw_initial_positions(self.scenario, self.trials, int(rng.integers(2**31)))
        self.state = self.dynamics.initial(pos0, None, self.params)
        self.observer.reset_trials(np.ones(self.trials, dtype=bool))  # blocks back to zero
        self.steps[:] = 0
        self._observe()
        return self.obs

    def _observe(self) -> None:
        pos, vel = self.dynamics.observe(self.state)
        self.obs = self.observer(pos, vel).copy()
        self.expert_now = expert(pos, vel, self.scenario)

    def step(self, actions: np.ndarray):
        """actions (B, N, D) -> observations (B, N, I), rewards (B, N), success (B,) (False
        where not checked this step), truncated (B,), the expert's actions at the new
        observations (B, N, D)."""
        sc = self.scenario
        u = clip_in_place(np.array(actions, dtype=float), sc.a_max)  # a copy: not the caller's
        pos = self.dynamics.observe(self.state)[0]
        a_star = self.expert_now
        before = robot_potential(pos, sc) if self.reward == "progress" else None
        self.state = self.dynamics.step(self.state, u, self.params, sc.dt_s)
        self.steps += 1
        pos = self.dynamics.observe(self.state)[0]
        if self.reward == "imitation":
            rewards = -((u - a_star) ** 2).sum(axis=-1)
        else:
            rewards = before - robot_potential(pos, sc)
        success = np.zeros(self.trials, dtype=bool)
        if (self.steps % self.check_every == 0).any():
            success = evaluate(pos, sc)["success"] & (self.steps % self.check_every == 0)
        self._observe()
        return self.obs, rewards, success, self.steps >= self.max_steps, self.expert_now


def _parallel_base():
    from pettingzoo import ParallelEnv

    return ParallelEnv


class SwarmParallelEnv(_parallel_base()):
    """One trial; agents "robot_0" .. "robot_{N-1}"; every agent ends with the episode."""

    metadata: ClassVar[dict] = {"name": "zenswarm_v0", "render_modes": []}

    def __init__(
        self,
        scenario: Scenario | None = None,
        reward: str = "imitation",
        max_steps: int = 1000,
        check_every: int = 10,
        policy_path=None,
    ):
        from gymnasium import spaces

        self.scenario = scenario or Scenario(20, 4)
        self.batch = SwarmBatch(self.scenario, 1, reward, max_steps, check_every, policy_path)
        n, d, a = self.scenario.n_robots, self.scenario.dim, self.scenario.a_max
        self.possible_agents = [f"robot_{i}" for i in range(n)]
        self.agents: list[str] = []
        size = self.batch.obs_size
        self._obs_space = spaces.Box(-np.inf, np.inf, (size,), np.float64)
        self._act_space = spaces.Box(-a, a, (d,), np.float64)
        self._no_action = np.zeros(d)  # a robot not in the step's actions

    def observation_space(self, agent):
        return self._obs_space

    def action_space(self, agent):
        return self._act_space

    def _by_agent(self, rows) -> dict:
        return dict(zip(self.possible_agents, rows, strict=True))

    def reset(self, seed=None, options=None):
        obs = self.batch.reset(seed)[0]
        self.agents = list(self.possible_agents)
        infos = self._by_agent([{"expert": row} for row in self.batch.expert_now[0]])
        return self._by_agent(obs), infos

    def step(self, actions):
        n = self.scenario.n_robots
        u = np.array([actions.get(a, self._no_action) for a in self.possible_agents], float)
        obs, rewards, success, truncated, a_star = self.batch.step(u[None])
        done, cut = bool(success[0]), bool(truncated[0]) and not bool(success[0])
        # every robot is an agent until the episode ends; after it, none answers
        by = self._by_agent if self.agents else (lambda rows: {})
        out = (
            by(obs[0]),
            by(rewards[0].tolist()),
            by([done] * n),
            by([cut] * n),
            by([{"expert": row} for row in a_star[0]]),
        )
        if done or cut:
            self.agents = []
        return out


def _vector_base():
    from gymnasium.vector import VectorEnv

    return VectorEnv


class SwarmVectorEnv(_vector_base()):
    """`num_envs` trials, each a sub-environment whose one agent is the whole swarm:
    observation (N, I), action (N, D), reward the mean of the robots' rewards. A trial that
    ends is reset on the next step (Gymnasium's next-step autoreset), from new positions."""

    metadata: ClassVar[dict] = {}

    def __init__(
        self,
        scenario: Scenario | None = None,
        num_envs: int = 4,
        reward: str = "imitation",
        max_steps: int = 1000,
        check_every: int = 10,
        policy_path=None,
    ):
        from gymnasium import spaces
        from gymnasium.vector import AutoresetMode
        from gymnasium.vector.utils import batch_space

        self.metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP}
        self.scenario = scenario or Scenario(20, 4)
        self.num_envs = num_envs
        self.batch = SwarmBatch(
            self.scenario, num_envs, reward, max_steps, check_every, policy_path
        )
        n, d, a = self.scenario.n_robots, self.scenario.dim, self.scenario.a_max
        size = self.batch.obs_size
        self.single_observation_space = spaces.Box(-np.inf, np.inf, (n, size), np.float64)
        self.single_action_space = spaces.Box(-a, a, (n, d), np.float64)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._ended = np.zeros(num_envs, dtype=bool)
        self._seed_rng = np.random.default_rng()

    def reset(self, *, seed=None, options=None):
        self._seed_rng = np.random.default_rng(seed)
        self._ended[:] = False
        obs = self.batch.reset(int(self._seed_rng.integers(2**31)))
        return obs, {"expert": self.batch.expert_now}

    def step(self, actions):
        obs, rewards, success, truncated, a_star = self.batch.step(actions)
        reward = rewards.mean(axis=1)
        terminated, truncated = success.copy(), truncated & ~success
        if self._ended.any():  # those ended last step start again now
            self._restart(self._ended)
            obs, a_star = self.batch.obs, self.batch.expert_now
            reward[self._ended] = 0.0
            terminated[self._ended] = truncated[self._ended] = False
        self._ended = terminated | truncated
        return obs, reward, terminated, truncated, {"expert": a_star}

    def _restart(self, which: np.ndarray) -> None:
        """New positions at rest for the trials `which`, their blocks back to zero."""
        b = self.batch
        pos0 = draw_initial_positions(
            self.scenario, int(which.sum()), int(self._seed_rng.integers(2**31))
        )
        b.state = merge_trials(b.state, b.dynamics.initial(pos0, None, b.params), which)
        b.observer.reset_trials(which)
        b.steps[which] = 0
        b._observe()


def merge_trials(state, fresh, which: np.ndarray):
    """A model's batched state with the trials `which` (B,) taken from `fresh` (one row per
    trial taken): every array field whose first axis is the batch's, in nested dataclasses
    too; other fields (the model's constants) stay."""
    import dataclasses

    changes = {}
    for f in dataclasses.fields(state):
        old, new = getattr(state, f.name), getattr(fresh, f.name)
        if dataclasses.is_dataclass(old) and not isinstance(old, type):
            changes[f.name] = merge_trials(old, new, which)
        elif isinstance(old, np.ndarray) and old.ndim and old.shape[0] == len(which):
            merged = old.copy()
            merged[which] = new
            changes[f.name] = merged
    return dataclasses.replace(state, **changes)
