"""radio_delay: the longest delay of the base setting and the active faults."""

import pytest

from agent.errors import ConfigError
from sim.faults import parse, radio_delay
from tests.sim.faults.helpers import plan


def test_the_delay_is_the_longest_active_one():
    p = plan(
        {"kind": "radio_delay", "at_tick": 10, "ticks": 2},
        {"kind": "radio_delay", "at_tick": 12, "until_tick": 14, "ticks": 5},
    )
    assert p.delay_ticks(9, 0) == 0 and p.delay_ticks(9, 1) == 1
    assert p.delay_ticks(10, 0) == 2 and p.delay_ticks(13, 0) == 5 and p.delay_ticks(30, 1) == 2


def test_a_delay_beyond_what_the_radio_keeps_is_refused():
    with pytest.raises(ConfigError, match=r"ticks 17 must be 0\.\.16"):
        parse([{"kind": "radio_delay", "at_tick": 0, "ticks": radio_delay.MAX_TICKS + 1}], 4)
