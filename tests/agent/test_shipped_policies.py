"""The trained policies that ship inside the package load, match the agent, and act."""

from pathlib import Path

import numpy as np
import pytest

from agent import policy

TRAINING_RECORD = Path(__file__).parents[2] / "benchmarks" / "results" / "training.jsonl"


@pytest.mark.parametrize("dim", [2, 3])
def test_shipped_policy_loads_and_matches_the_agent(dim):
    path = policy.shipped_path(dim)
    assert path.is_file(), f"no shipped {dim}D policy at {path}"
    pol = policy.load(path, dim=dim, setting=policy.Setting(6.0, 3.0, 5.0))
    assert pol.manifest.metrics["validation"], "shipped without validation metrics"
    m = pol.manifest
    z = np.random.default_rng(0).normal(size=(8, policy.n_inputs(dim, m.exchanges, m.group_relay)))
    np.testing.assert_allclose(pol.act(z), pol.act_torch(z), atol=1e-12)


def test_shipped_policies_come_from_the_documented_recipes():
    import json
    from dataclasses import asdict

    from sim.recipes import Setting
    from sim.train import CURRICULA, RECIPES

    for dim, stages in CURRICULA.items():  # the last stage's configuration, from the first's
        training = policy.load(policy.shipped_path(dim), dim=dim).manifest.training
        # A setting field added since the policy was trained reads as its default.
        training["settings"] = [asdict(Setting(**s)) for s in training["settings"]]
        expected = json.loads(json.dumps(asdict(RECIPES[stages[-1]])))
        keys = ("dim", "settings", "exchange", "architecture", "scale_inputs", "exchanges")
        for key in (*keys, "group_relay", "hidden", "setting_inputs", "start_beta"):
            assert training[key] == expected[key], key
        if len(stages) > 1:
            # from the stage before: its run directory (zenswarm train names it), its policy as
            # it shipped before this stage replaced it, or a run of it that
            # benchmarks/results/training.jsonl records
            start = training["init_from"]
            recorded = {
                line["policy"]
                for line in map(json.loads, TRAINING_RECORD.read_text().splitlines())
                if line["recipe"] == stages[-2] and "policy" in line
            }
            assert (
                stages[-2] in start
                or start == f"agent/policies/segregation_{dim}d.pt"
                or start in recorded
            ), start
