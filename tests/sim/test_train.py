"""DAgger training: a --quick run learns (beats an untrained policy), checkpoints resume."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from agent import policy as policy_mod
from agent.features import own_velocity
from sim import train as trainer
from sim.gnn import GNNController
from sim.rollout import rollout
from sim.scenario import Scenario, draw_initial_positions


def imitation_error(pol: policy_mod.Policy, cfg: trainer.TrainConfig) -> float:
    """MSE to the expert on fresh expert-driven episodes (held-out seed)."""
    z, u = trainer.collect(cfg, cfg.scenario(0), None, np.ones(4, dtype=bool), seed=999)
    return float(np.mean((pol.act(z.astype(np.float64)) - u) ** 2))


def closed_loop_overlap(pol: policy_mod.Policy) -> float:
    sc = Scenario(20, 5)
    pos0 = draw_initial_positions(sc, 6, seed=4242)
    run = rollout(sc, GNNController(pol, sc), pos0, 800, every=100)
    return float(run.metrics["intersection"][-1].mean())


@pytest.mark.slow
def test_quick_training_improves_on_an_untrained_policy(tmp_path):
    cfg = replace(trainer.RECIPES["paper"], **trainer.QUICK)
    trained = policy_mod.load(trainer.train(cfg, tmp_path, progress=False), dim=2)
    torch.manual_seed(123)
    untrained = policy_mod.from_module(policy_mod.build(2), trainer.manifest_for(cfg, {}))
    assert imitation_error(trained, cfg) < 0.5 * imitation_error(untrained, cfg)
    assert closed_loop_overlap(trained) < closed_loop_overlap(untrained)
    assert trained.manifest.training["episodes"] == cfg.episodes
    assert trained.manifest.metrics["validation"]


def tiny_config() -> trainer.TrainConfig:
    """A training run of seconds: 4 episodes of 20 steps, validated on 2 small trials."""
    return replace(
        trainer.RECIPES["paper"],
        episodes=4,
        parallel=2,
        episode_steps=20,
        updates_per_episode=2,
        validate_every=2,
        validation=(trainer.ValConfig(8, 2, trials=2, steps=40),),
    )


def test_checkpoints_resume_and_refuse_another_configuration(tmp_path):
    tiny = tiny_config()
    trainer.train(tiny, tmp_path, progress=False)
    saved = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    assert saved["episode"] == 4
    trainer.train(replace(tiny, episodes=6), tmp_path, resume=True, progress=False)
    assert torch.load(tmp_path / "checkpoint.pt", weights_only=False)["episode"] == 6
    from agent.errors import ConfigError

    with pytest.raises(ConfigError, match="another configuration"):
        trainer.train(replace(tiny, episodes=8, lr=1e-3), tmp_path, resume=True, progress=False)


def test_the_best_state_of_an_unfinished_run_can_be_exported(tmp_path):
    tiny = tiny_config()
    trainer.train(tiny, tmp_path, progress=False)
    (tmp_path / "policy.pt").unlink()
    path = trainer.export_checkpoint(tmp_path)
    pol = policy_mod.load(path, dim=2)
    assert pol.manifest.metrics["exported_at_episode"] == 4


def test_a_mixture_over_settings_trains_a_policy_that_takes_its_run_s_setting(tmp_path):
    settings = (
        trainer.Setting(8, 2, 2.0, 4.0, 5.0, goal=False),
        trainer.Setting(10, 2, 4.0, 8.0, 11.0, goal=False),
    )
    cfg = replace(tiny_config(), settings=settings, setting_inputs=True, scale_inputs=True)
    pol = policy_mod.load(trainer.train(cfg, tmp_path, progress=False), dim=2)
    m = pol.manifest
    assert m.setting_inputs and m.trained_range == {
        "radius_m": [5.0, 11.0],
        "d_same_m": [2.0, 4.0],
        "d_diff_m": [4.0, 8.0],
    }
    # The setting's inputs are scaled by the largest value of each in training.
    assert pol.module.state_dict()["in_scale"][-3:].tolist() == [11.0, 4.0, 8.0]
    sc = Scenario(8, 2, d_same_m=3.0, d_diff_m=6.0, radius_m=8.0)
    run = rollout(sc, GNNController(pol, sc), draw_initial_positions(sc, 2, seed=1), 20)
    assert np.isfinite(run.final_pos).all()


def test_a_second_stage_starts_from_the_first_stage_s_policy(tmp_path):
    first = trainer.train(tiny_config(), tmp_path / "first", progress=False)
    start = policy_mod.load(first, dim=2)
    second = replace(tiny_config(), init_from=str(first), episodes=2, lr=0.0)
    pol = policy_mod.load(trainer.train(second, tmp_path / "second", progress=False), dim=2)
    z = np.random.default_rng(0).normal(size=(10, pol.w1.shape[1]))  # lr 0: the same weights
    np.testing.assert_allclose(pol.act(z), start.act(z), atol=1e-12)
    other = replace(tiny_config(), init_from=str(first), group_relay=True)
    from agent.errors import ConfigError

    with pytest.raises(ConfigError, match="another architecture"):
        trainer.train(other, tmp_path / "third", progress=False)


def test_aggregation_settings_start_where_table_1_does_and_validation_counts_a_dispersing_swarm():
    from agent.errors import ConfigError
    from sim import controllers
    from sim.metrics import evaluate
    from sim.scenario import Task

    cfg = tiny_config()
    agg = trainer.ValConfig(8, 2, trials=3, steps=300, radius_m=4.0, d_same_m=10.0, d_diff_m=5.0)
    sc = cfg.scenario_of(agg)
    assert sc.task is Task.AGGREGATION and cfg.scenario_of(cfg.validation[0]).task.value == (
        "segregation"
    )
    # The segregated start: one cluster per group, each far from the other.
    pos0, vel0 = trainer.initial_state(sc, "segregated", 3, seed=5)
    m = evaluate(pos0, Scenario(8, 2))
    assert (m["components"] == 2).all() and (m["r_avg_diff"] > 2 * m["r_avg_same"]).all()
    assert not vel0.any()
    # A swarm flying apart ends with r_avgAA > r_avgAB as often as not: validation calls that
    # dispersed; the expert itself is not.
    fleeing = rollout(sc, lambda p, v: np.clip(p, -1.0, 1.0), pos0, 300, every=300)
    assert trainer.dispersed(fleeing, sc, pos0, vel0, 300).all()
    expert = rollout(sc, lambda p, v: controllers.expert(p, v, sc), pos0, 300, every=300)
    assert not trainer.dispersed(expert, sc, pos0, vel0, 300).any()
    # A moving start: drawn positions, every trial drifting, no robot faster than the bound.
    pos, vel = trainer.initial_state(sc, "moving", 3, seed=5)
    np.testing.assert_array_equal(pos, trainer.initial_state(sc, "random", 3, seed=5)[0])
    speed = np.linalg.norm(vel, axis=-1)
    assert (speed.mean(axis=1) > 0).all()
    assert speed.max() <= 1.25 * trainer.MOVING_START_MPS
    assert trainer.validation_name(agg) == "8_2_R4_d10-5"
    seg_start = replace(agg, start="segregated")
    assert trainer.validation_name(seg_start) == "8_2_R4_d10-5_segregated"
    with pytest.raises(ConfigError, match="start 'clustered'"):
        replace(cfg, validation=(replace(agg, start="clustered"),))


def test_the_censored_loss_takes_a_clipped_label_as_at_least_its_bound():
    loss = trainer.censored_mse(1.0)
    raw = torch.tensor([1.5, -1.5, 0.5, -0.4, 1.5, 0.2])
    label = torch.tensor([1.0, -1.0, 1.0, -1.0, 0.3, 0.2])
    # beyond a bound label in its direction: free; short of it, or at an inner label: squared
    expected = torch.tensor([0.0, 0.0, 0.5, 0.6, 1.2, 0.0]) ** 2
    assert torch.isclose(loss(raw, label), expected.mean())
    assert torch.isclose(torch.nn.MSELoss()(raw, label), ((raw - label) ** 2).mean())


def test_galilean_samples_show_the_expert_braking_a_swarm_that_drifts_as_a_whole():
    """The same rollouts seen moving at a common velocity: the own-velocity input carries the
    drift, and the expert's answer to it is to brake (its −v_i term)."""
    from sim.recipes import Setting

    test_setting = Setting(20, 5, 5.0, 10.0, 12.0, goal=False)  # where the segregated start rests
    cfg = replace(
        tiny_config(), settings=(test_setting,), episode_steps=30, max_samples_per_round=10_000
    )
    sc = cfg.scenario(0)
    still = np.ones(20, dtype=bool)  # 20 trials: 20 drifts
    # From the expert's segregated rest state, where its pair forces are near zero, no goal.
    args = (sc, None, still, 7, False, "segregated")
    z0, u0 = trainer.collect(cfg, *args)
    z1, u1 = trainer.collect(replace(cfg, galilean=0.5), *args)
    assert len(z1) == len(z0) + len(z0) // 2
    own = own_velocity(2)
    drift, answer = z1[len(z0) :, own], u1[len(z0) :]
    # at rest the expert is still; drifting, it brakes: −v_i, clipped
    assert np.percentile(np.abs(u0), 99) < 0.05
    off = np.abs(answer - np.clip(-drift, -1.0, 1.0))
    assert np.percentile(off, 99) < 0.1


def test_a_damping_stage_brakes_a_swarm_moving_as_a_whole_by_the_prior_it_adds(tmp_path):
    """A stage of 0 episodes with a damping prior only edits the policy it starts from: −κ·v_i
    on its linear path (and held there when a stage trains with it)."""
    from agent.errors import ConfigError

    cfg = replace(tiny_config(), architecture="mlp+linear")  # a linear path that learns
    first = trainer.train(cfg, tmp_path / "first", progress=False)
    edit = replace(cfg, episodes=0, damping_prior=0.8, init_from=str(first))
    damped = policy_mod.load(trainer.train(edit, tmp_path / "damped", progress=False), dim=2)
    start = policy_mod.load(first, dim=2)
    z = np.zeros((1, start.w1.shape[1]))
    own = own_velocity(2)
    z[0, own] = [0.3, -0.2]  # a robot moving, everything else zero
    np.testing.assert_allclose(damped.act(z) - start.act(z), [[-0.24, 0.16]], atol=1e-12)
    held = replace(cfg, episodes=2, damping_prior=0.8, init_from=str(first), lr=1e-2)
    trained = policy_mod.load(trainer.train(held, tmp_path / "held", progress=False), dim=2)
    diagonal = trained.w_lin[[0, 1], [own.start, own.start + 1]]
    np.testing.assert_array_equal(diagonal, damped.w_lin[[0, 1], [own.start, own.start + 1]])
    assert not np.array_equal(trained.w_lin, damped.w_lin)  # the rest of the path did learn
    with pytest.raises(ConfigError, match="0 episodes edits a policy"):
        trainer.train(replace(edit, init_from=None), tmp_path / "none", progress=False)


@pytest.mark.slow
def test_a_policy_with_the_expert_s_damping_answers_velocity_as_the_expert_and_nothing_else(
    tmp_path,
):
    """The network blind to absolute velocities (every hop's f6 block), the velocity answer
    −v_i exactly: a common velocity added to a robot and all its neighbours changes the command
    by −v, before training and after it."""
    cfg = replace(tiny_config(), architecture="mlp+linear", expert_damping=True)
    pol = policy_mod.load(trainer.train(cfg, tmp_path / "run", progress=False), dim=2)
    rng = np.random.default_rng(3)
    z = rng.normal(scale=0.3, size=(50, pol.w1.shape[1]))
    drift = np.array([0.3, -0.2])
    moved = z.copy()
    for col in trainer.velocity_columns(2, cfg.exchanges).reshape(-1, 2):
        moved[:, col.numpy()] += drift  # each hop's block of summed velocities moves too
    answer = pol.act(moved) - pol.act(z)
    unclipped = (np.abs(pol.act(moved)) < 1 - 1e-9).all(1) & (np.abs(pol.act(z)) < 1 - 1e-9).all(1)
    assert unclipped.sum() >= 10
    np.testing.assert_allclose(
        answer[unclipped], np.broadcast_to(-drift, answer[unclipped].shape), atol=1e-9
    )


def test_an_odd_stage_trains_a_plain_start_into_a_policy_that_flips_with_its_inputs(tmp_path):
    from agent.errors import ConfigError

    cfg = replace(tiny_config(), architecture="mlp+linear", group_relay=True)
    first = trainer.train(cfg, tmp_path / "first", progress=False)
    odd = replace(cfg, odd=True, init_from=str(first), lr=1e-2)
    pol = policy_mod.load(trainer.train(odd, tmp_path / "odd", progress=False), dim=2)
    assert pol.manifest.odd
    sign = policy_mod.parity(2, cfg.exchanges, True, False)
    z = np.random.default_rng(5).normal(scale=0.3, size=(50, len(sign)))
    np.testing.assert_allclose(pol.act(z * sign), -pol.act(z), atol=1e-12)
    assert np.abs(pol.act(np.zeros(len(sign)))).max() < 1e-15  # alone and at rest: still
    assert np.abs(pol.act(z)).max() > 1e-3
    with pytest.raises(ConfigError, match="another architecture"):  # an odd start stays odd
        trainer.train(replace(cfg, init_from=str(tmp_path / "odd" / "policy.pt")), tmp_path / "x")


def test_validation_beside_the_training_gives_the_run_that_validating_in_line_gives(tmp_path):
    """The validations in a child process (the second core) while DAgger goes on: the same
    history, the same chosen checkpoint and weights, and no child left after the run."""
    import multiprocessing
    import os

    from sim.validator import background_workers

    cfg = replace(tiny_config(), episodes=6)
    assert background_workers(cfg) == 0  # validations of a second: in line, no child to start
    if len(os.sched_getaffinity(0)) >= 2:  # a curriculum's: beside the training
        assert background_workers(trainer.RECIPES["settings-ratio-input-group-relay"]) == 1
    runs = {}
    for workers in (0, 1):
        out = tmp_path / f"workers{workers}"
        pol = policy_mod.load(
            trainer.train(cfg, out, progress=False, validation_workers=workers), dim=2
        )
        history = (out / "history.json").read_text()
        runs[workers] = (pol, history)
        assert multiprocessing.active_children() == []
    (inline, inline_history), (beside, beside_history) = runs[0], runs[1]
    assert beside_history == inline_history
    assert inline_history.count('"validation"') == 3
    assert beside.manifest.metrics == {
        **inline.manifest.metrics,
        "wall_s": beside.manifest.metrics["wall_s"],
    }
    np.testing.assert_array_equal(beside.w1, inline.w1)


def test_a_resumed_run_validates_what_its_checkpoint_left_unvalidated(tmp_path):
    cfg = tiny_config()
    trainer.train(cfg, tmp_path, progress=False, validation_workers=0)
    ckpt = tmp_path / "checkpoint.pt"
    saved = torch.load(ckpt, weights_only=False)
    last = saved["history"][-1]
    metrics = last.pop("validation")  # as if stopped while the last validation still ran
    saved["unvalidated"] = [(last["episode"], saved["model"])]
    torch.save(saved, ckpt)
    trainer.train(cfg, tmp_path, resume=True, progress=False, validation_workers=1)
    resumed = torch.load(ckpt, weights_only=False)
    assert resumed["history"][-1]["validation"] == metrics
    assert resumed["unvalidated"] == []


def test_a_validation_that_fails_in_its_process_stops_the_training_with_its_error():
    from sim.validator import Validator

    validator = Validator(tiny_config(), workers=1)
    try:
        validator.submit(2, {"not_a_weight": torch.zeros(1)})
        with pytest.raises(RuntimeError, match=r"validating episode 2 failed:(.|\n)*not_a_weight"):
            validator.done()
    finally:
        validator.close()
    assert validator.child is None
