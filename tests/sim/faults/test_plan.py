"""The fault taxonomy as a whole: every kind has its module and rule, a plan parses and
records itself, and a bad entry is refused with one line naming the entry and the field."""

import pytest

from agent.errors import ConfigError
from sim.faults import MODULES, RULES, FaultKind, Plan, parse

EVERY_KIND = [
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


def test_every_kind_has_its_own_module_and_the_registry_holds_every_module():
    from pathlib import Path

    assert [m.RULE.kind for m in MODULES] == list(FaultKind)
    for module in MODULES:
        assert module.__name__ == f"sim.faults.{module.RULE.kind}"
    folder = Path(MODULES[0].__file__).parent
    on_disk = {p.stem for p in folder.glob("*.py")} - {"__init__", "base"}
    assert on_disk == {m.RULE.kind for m in MODULES}
    assert {r.applied_by for r in RULES.values()} == {
        "agent",
        "radio",
        "coordinator",
        "sim-server",
    }


def test_every_kind_parses_and_records_itself():
    p = Plan(parse(EVERY_KIND, 6))
    assert [f.kind for f in p.faults] == list(FaultKind)
    assert p.records()[3] == {
        "kind": "radio_loss",
        "at_tick": 0,
        "until_tick": None,
        "robots": [],
        "rate": 0.3,
    }
    # A record is a plan entry again: what result.json lists can be replayed.
    again = [{k: v for k, v in r.items() if v is not None} for r in p.records()]
    assert parse(again, 6) == p.faults


@pytest.mark.parametrize(
    ("item", "message"),
    [
        ({"kind": "melt", "at_tick": 1}, "kind must be one of kill, restart"),
        ({"kind": "kill", "at_tick": -1, "robots": [1]}, "at_tick -1"),
        ({"kind": "kill", "at_tick": 1}, "kill needs robots"),
        ({"kind": "kill", "at_tick": 1, "robots": [9]}, "robots [9] must be ids in 0..5"),
        ({"kind": "kill", "at_tick": 1, "until_tick": 5, "robots": [1]}, "takes no until_tick"),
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


def test_a_live_plan_places_each_kind_at_the_next_tick():
    from sim.faults import LivePlan

    live = LivePlan(parse([EVERY_KIND[0]], 6), 6)
    for item in EVERY_KIND[1:]:
        request = {k: v for k, v in item.items() if k not in ("at_tick", "until_tick")}
        if "until_tick" in item:
            request["for_ticks"] = 3
        done = live.add(request, next_tick=40)
        assert done["at_tick"] == 40 and done["kind"] == item["kind"]
    assert live.add({"kind": "kill", "robots": [4]}, next_tick=41)["at_tick"] == 41
    assert live.rejoin_tick(2, 40) == 43 and live.delay_ticks(40, 0) == 2
    assert live.killed(1, 5) and live.killed(4, 41) and not live.killed(4, 40)
    # What every other process receives rebuilds the same plan.
    other = LivePlan(parse([EVERY_KIND[0]], 6), 6)
    other.set_live(live.live)
    assert other.faults == live.faults
    with pytest.raises(ConfigError, match="for_ticks 0"):
        live.add({"kind": "freeze", "robots": [1], "for_ticks": 0}, next_tick=42)


def test_an_agent_asks_the_fault_questions_only_when_a_fault_of_its_own_names_it():
    from sim.faults import LivePlan

    live = LivePlan(parse([{"kind": "radio_loss", "at_tick": 0, "rate": 0.5}], 6), 6)
    assert not any(live.agent_faulted(r) for r in range(6))  # the radio's fault, not theirs
    live.add({"kind": "freeze", "robots": [2], "for_ticks": 5}, next_tick=10)
    assert live.agent_faulted(2) and not live.agent_faulted(3)  # the new tuple is seen
    live.add({"kind": "kill", "robots": [4]}, next_tick=12)
    assert [r for r in range(6) if live.agent_faulted(r)] == [2, 4]
    assert live.silent(2, 12) and live.halts(4, 12) and not live.halts(3, 12)
