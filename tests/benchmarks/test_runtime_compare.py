"""The side-by-side runtime benchmark's pairing of two versions' rounds."""

from benchmarks.runtime_compare import paired, paired_table


def _lockstep(ticks_per_s: float, cpu: float) -> dict:
    return {
        "robots": 20,
        "rate_hz": None,
        "rt_priority": 10,
        "ticks_per_s": ticks_per_s,
        "cpu_ms_per_tick": cpu,
    }


def _realtime(p99: float, missed: int) -> dict:
    return {
        "robots": 20,
        "rate_hz": 20.0,
        "rt_priority": 10,
        "ticks_per_s": 20.1,
        "mocap_to_cmd_ms_p99": p99,
        "missed_commands": missed,
    }


def test_each_round_is_a_pair_and_lower_is_better_for_costs():
    by_round = {
        "base": [
            [_lockstep(50.0, 40.0), _realtime(10.0, 0)],
            [_lockstep(40.0, 50.0), _realtime(20.0, 4)],
            [_lockstep(30.0, 60.0), _realtime(30.0, 4)],
        ],
        "tree": [
            [_lockstep(55.0, 36.0), _realtime(12.0, 3)],
            [_lockstep(36.0, 55.0), _realtime(10.0, 2)],
            [_lockstep(36.0, 54.0), _realtime(15.0, 8)],
        ],
    }
    lockstep, realtime = paired(by_round)
    assert lockstep["ticks_per_s"] == {
        "ratio_median": 1.1,
        "ratio_range": [0.9, 1.2],
        "tree_better_rounds": "2 of 3",
    }
    assert lockstep["cpu_ms_per_tick"]["tree_better_rounds"] == "2 of 3"  # 36 < 40, 54 < 60
    assert lockstep["cpu_ms_per_tick"]["ratio_median"] == 0.9
    assert "ticks_per_s" not in realtime  # a realtime run's rate is fixed
    assert realtime["mocap_to_cmd_ms_p99"] == {
        "ratio_median": 0.5,
        "ratio_range": [0.5, 1.2],
        "tree_better_rounds": "2 of 3",
    }
    # A round whose base missed nothing has no ratio: the two rounds with misses pair.
    assert realtime["missed_commands"]["tree_better_rounds"] == "1 of 2"
    table = paired_table([lockstep, realtime])
    assert "N = 20 @ 20 Hz, rt 10 | mocap_to_cmd_ms_p99 | 0.5 (0.5-1.2) | 2 of 3" in table
