"""The fault taxonomy: a plan parses or is refused naming the field; each kind answers the
questions of the process that applies it."""

import numpy as np
import pytest

from agent.errors import ConfigError
from sim.faults import FaultKind, Plan, parse


def plan(*items, n=6):
    return Plan(parse(list(items), n))


def test_every_kind_parses_and_records_itself():
    raw = [
        {"kind": "kill", "at_tick": 5, "robots": [1]},
        {"kind": "restart", "at_tick": 5, "until_tick": 9, "robots": [2]},
        {"kind": "freeze", "at_tick": 5, "until_tick": 9, "robots": [3]},
        {"kind": "radio_loss", "at_tick": 0, "rate": 0.3},
        {"kind": "radio_delay", "at_tick": 0, "ticks": 2},
        {"kind": "radio_partition", "at_tick": 1, "until_tick": 4, "robots": [0, 1]},
        {"kind": "mocap_dropout", "at_tick": 2, "until_tick": 3, "robots": [4]},
        {"kind": "mocap_noise", "at_tick": 0, "noise_m": 0.01},
        {"kind": "clock_stall", "at_tick": 7, "stall_s": 0.5},
    ]
    p = Plan(parse(raw, 6))
    assert [f.kind for f in p.faults] == list(FaultKind)
    assert p.records()[3] == {
        "kind": "radio_loss",
        "at_tick": 0,
        "until_tick": None,
        "robots": [],
        "rate": 0.3,
    }


def test_windows_and_robots():
    p = plan({"kind": "freeze", "at_tick": 5, "until_tick": 9, "robots": [3]})
    assert [p.silent(3, t) for t in (4, 5, 8, 9)] == [False, True, True, False]
    assert not p.silent(2, 6)
    p = plan({"kind": "mocap_dropout", "at_tick": 2}, {"kind": "kill", "at_tick": 4, "robots": [1]})
    assert p.mocap_dropped(0, 100) and p.mocap_dropped(5, 2)  # no robots: all, to the end
    assert p.kill_tick(1) == 4 and p.kill_tick(0) is None


def test_radio_faults_combine_with_the_base_settings():
    p = plan(
        {"kind": "radio_loss", "at_tick": 10, "until_tick": 20, "rate": 0.5},
        {"kind": "radio_delay", "at_tick": 10, "ticks": 2},
        {"kind": "radio_partition", "at_tick": 10, "until_tick": 20, "robots": [0, 1, 2]},
    )
    assert p.loss_rate(5, 0.1) == 0.1 and p.loss_rate(15, 0.1) == 0.5
    assert p.delay_ticks(9, 0) == 0 and p.delay_ticks(30, 1) == 2
    cut = p.cut_links(15, 6)
    assert cut[0, 3] and cut[3, 0] and not cut[0, 1] and not cut[3, 4]
    assert p.cut_links(20, 6) is None  # healed


def test_a_clock_stall_is_an_event_and_noise_a_window():
    p = plan(
        {"kind": "clock_stall", "at_tick": 7, "stall_s": 0.5},
        {"kind": "mocap_noise", "at_tick": 3, "until_tick": 5, "noise_m": 0.2, "robots": [1]},
    )
    assert p.stall_s(7) == 0.5 and p.stall_s(8) == 0.0
    assert p.mocap_noise_m(1, 4, 0.01) == 0.2 and p.mocap_noise_m(0, 4, 0.01) == 0.01
    assert np.isclose(p.mocap_noise_m(1, 5, 0.0), 0.0)


@pytest.mark.parametrize(
    ("item", "message"),
    [
        ({"kind": "melt", "at_tick": 1}, "kind must be one of kill, restart"),
        ({"kind": "kill", "at_tick": -1, "robots": [1]}, "at_tick -1"),
        ({"kind": "kill", "at_tick": 1}, "kill needs robots"),
        ({"kind": "kill", "at_tick": 1, "robots": [9]}, "robots [9] must be ids in 0..5"),
        ({"kind": "freeze", "at_tick": 5, "until_tick": 5, "robots": [1]}, "until_tick 5"),
        ({"kind": "radio_loss", "at_tick": 0, "rate": 1.0}, "rate 1.0 must be a rate in [0, 1)"),
        ({"kind": "radio_loss", "at_tick": 0}, "rate None"),
        ({"kind": "radio_delay", "at_tick": 0, "ticks": 1.5}, "ticks 1.5"),
        ({"kind": "clock_stall", "at_tick": 0, "stall_s": 0}, "stall_s 0"),
        ({"kind": "kill", "at_tick": 1, "robots": [1], "rate": 0.1}, "kill takes no rate"),
        ("kill", "is not a table"),
    ],
)
def test_a_bad_fault_is_refused_naming_the_field(item, message):
    with pytest.raises(ConfigError) as err:
        parse([item], 6)
    assert message in str(err.value) and str(err.value).startswith("faults[0]")
