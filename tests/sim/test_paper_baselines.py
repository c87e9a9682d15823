"""On the paper's published inits: what the expert and the local controller are known to do.

Slow: run by `make test` after the fast suite. The full tables are benchmarks/baselines.py.
"""

import numpy as np
import pytest

from sim import controllers
from sim.rollout import rollout
from sim.scenario import Scenario, load_initial_positions

pytestmark = pytest.mark.slow


def paper_run(paper_inits, name, n, w, law, trials, steps, task="segregation", dim=2):
    prefix = "Testsegregate3D" if dim == 3 else "Testsegregate"
    d_same, d_diff = (5.0, 10.0) if task == "segregation" else (10.0, 5.0)
    scenario = Scenario(n, w, dim=dim, task=task, d_same_m=d_same, d_diff_m=d_diff)
    path = paper_inits / f"{prefix}_initPos_Agent{n}_GR{w}_CR12_Samples42.npy"
    pos0 = load_initial_positions(path, scenario, trials)
    return rollout(scenario, lambda p, v: law(p, v, scenario), pos0, steps, every=20)


def test_expert_segregates_paper_20_5_within_a_few_hundred_steps(paper_inits):
    r = paper_run(paper_inits, "expert", 20, 5, controllers.expert, trials=20, steps=1500)
    sts = r.steps_to_success()
    assert (sts >= 0).all()
    assert 100 <= np.median(sts) <= 800


def test_local_controller_gets_stuck_with_extra_clusters_at_100_5(paper_inits):
    r = paper_run(paper_inits, "local", 100, 5, controllers.local, trials=10, steps=3000)
    final_components = r.metrics["components"][-1]
    assert (final_components > 5).mean() >= 0.5
    assert r.metrics["success"][-1].mean() <= 0.5


@pytest.mark.parametrize(("n", "w", "dim"), [(100, 5, 2), (30, 5, 3)])
def test_expert_aggregates(paper_inits, n, w, dim):
    r = paper_run(
        paper_inits, "expert", n, w, controllers.expert, 10, 1500, task="aggregation", dim=dim
    )
    same, diff = r.metrics["r_avg_same"][-1], r.metrics["r_avg_diff"][-1]
    assert (same > diff).all()
    assert same.mean() < 15  # compact, not blown apart
