"""The runtime benchmark's CPU sampler counts the rounds of a run, not its start-up or its
tear-down, also for a run that lasts a second or two."""

from benchmarks.runtime_speed import Sampler


def test_the_cpu_window_is_the_runs_rounds():
    sampler = Sampler()
    # Snapshots every 0.25 s: a start-up (one core's worth per second for the agent), the
    # rounds (half a core), a tear-down (two cores).
    cpu = 0.0
    for k in range(17):
        t = 0.25 * k
        cpu += 0.25 * (1.0 if t <= 1.0 else 0.5 if t <= 3.0 else 2.0)
        sampler.snapshots.append((t, {7: ("agent", cpu)}))
    rounds = sampler.cpu_cores_by_role(1.25, 3.0)
    assert abs(rounds["agent"] - 0.5) < 1e-9
    assert sampler.cpu_cores_by_role(3.6, 3.8) == {}  # fewer than two snapshots: no figure
    assert sampler.cpu_cores_by_role(1.25)["agent"] > 0.5  # to the end: the tear-down with it
