"""Key expressions: built in one place, parsed back, bad names refused."""

import pytest

from agent.errors import ConfigError
from agent.keys import ROBOT_TOPICS, Keys


def test_keys_live_under_the_swarm_prefix_and_parse_back():
    keys = Keys("lab-1")
    assert keys.truth == "zenswarm/lab-1/truth"
    assert keys.fault_inject == "zenswarm/lab-1/fault/inject"
    assert keys.fault_active == "zenswarm/lab-1/fault/active"
    for topic in ROBOT_TOPICS:
        key = keys.robot(topic, 17)
        assert key == f"zenswarm/lab-1/{topic}/17"
        assert keys.robot_id(key, topic) == 17
        assert keys.all_robots(topic) == f"zenswarm/lab-1/{topic}/*"


@pytest.mark.parametrize(
    "key",
    [
        "zenswarm/lab-1/tx/",
        "zenswarm/lab-1/tx/-3",
        "zenswarm/lab-1/tx/3/4",
        "zenswarm/other/tx/3",
        "zenswarm/lab-1/tx/1e3",
        "zenswarm/lab-1/tx/" + "9" * 12,
        42,
    ],
)
def test_foreign_or_malformed_keys_give_no_id(key):
    assert Keys("lab-1").robot_id(key, "tx") is None


@pytest.mark.parametrize("name", ["", "a/b", "a*", "x" * 65, "sp ace"])
def test_bad_swarm_names_are_refused(name):
    with pytest.raises(ConfigError, match="swarm"):
        Keys(name)
