"""Swarm files: a TOML run description with a schema version; bad files are refused in one line."""

from pathlib import Path

import pytest

from agent.errors import ConfigError
from deploy.swarmfile import load_spec

DEMO = Path(__file__).parents[2] / "deploy" / "swarms" / "demo.toml"


def write(tmp_path, text):
    path = tmp_path / "swarm.toml"
    path.write_text(text)
    return path


def test_the_demo_swarm_file_describes_the_demo():
    spec = load_spec(DEMO)
    sc = spec.scenario
    assert (sc.n_robots, sc.n_groups, sc.dim, spec.ticks, spec.seed) == (20, 4, 2, 600, 1)
    assert spec.radio == "radio" and spec.swarm == "demo" and spec.policy.endswith("_2d.pt")


def test_every_section_reaches_the_run_spec(tmp_path):
    spec = load_spec(
        write(
            tmp_path,
            """schema = 1
[swarm]
robots = 30
groups = 3
task = "aggregation"
[params]
radius_m = 8
[clock]
ticks = 50
wait_s = 2.5
rt_priority = 10
[radio]
delay_ticks = 2
loss = 0.3
seed = 9
[mocap]
noise_m = 0.01
estimator = "kalman"
[network]
mode = "router"
[[faults]]
kind = "kill"
at_tick = 20
robots = [3, 7]
""",
        )
    )
    sc = spec.scenario
    assert (sc.n_robots, sc.n_groups, sc.task.value, sc.radius_m) == (30, 3, "aggregation", 8.0)
    assert (sc.d_same_m, sc.d_diff_m) == (10.0, 5.0)  # the task's defaults
    assert (spec.ticks, spec.wait_s, spec.radio_delay_ticks, spec.radio_loss) == (50, 2.5, 2, 0.3)
    assert (spec.radio_seed, spec.estimator, spec.mocap_noise_m) == (9, "kalman", 0.01)
    assert spec.rt_priority == 10 and spec.network == "router"
    assert spec.plan.killed(7, 20) and not spec.plan.killed(7, 19)
    assert not spec.plan.killed(4, 10**6)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[swarm]\nrobots = 5", "schema = None, expected 1"),
        ("schema = 2\n[swarm]\nrobots = 5", "schema = 2"),
        ("schema = 1\n[swarm]\ngroups = 2", "swarm.robots is missing"),
        ("schema = 1\n[swarm]\nrobots = '5'", "swarm.robots = '5' must be an integer"),
        ("schema = 1\n[swarm]\nrobots = 5\n[params]\nd_same_m = 'x'", "= 'x' must be a number"),
        ("schema = 1\n[swarm]\nrobots = 5\n[policy]\nfile = 3", "file = 3 must be a string"),
        ("schema = 1\n[swarm]\nrobots = 5\n[radios]\nloss = 0.1", "unknown section [radios]"),
        ("schema = 1\n[swarm]\nrobots = 5\n[radio]\ndelay = 1", "unknown key radio.delay"),
        ("schema = 1\n[swarm]\nrobots = 5\n[radio]\nloss = 1.5", "loss 1.5 must lie in"),
        ("schema = 1\n[swarm]\nrobots = 5\n[radio]\ndelay_ms = -5", "delay_ms -5.0 must be"),
        (
            "schema = 1\n[swarm]\nrobots = 5\n[radio]\ndelay_ms = 30\ndelay_ticks = 1",
            "give delay_ticks or delay_ms, not both",
        ),
        (
            "schema = 1\n[swarm]\nrobots = 5\n[radio]\ndelay_ms = 200",
            "delay_ms 200 (4 ticks) exceeds max_peer_age_ticks 3",
        ),
        (
            "schema = 1\n[swarm]\nrobots = 5\n[clock]\nmode = 'realtime'\n[radio]\ndelay_ms = 150",
            "delay_ms 150 is not below max_peer_age_ticks 3 periods at 20 Hz",
        ),
        (
            "schema = 1\n[swarm]\nrobots = 5\n[clock]\nmode = 'realtime'\n[radio]\ndelay_ticks = 1",
            "delay_ticks is lockstep only; in realtime give delay_ms",
        ),
        ("schema = 1\n[swarm]\nrobots = 5\n[clock]\nmode = 'fast'", "clock.mode = 'fast'"),
        ("schema = 1\n[swarm]\nrobots = 5\n[mocap]\nestimator = 'ekf'", "estimator: 'ekf'"),
        ("schema = 1\n[swarm]\nrobots = 5\n[clock]\nrt_priority = 100", "rt_priority 100"),
        ("schema = 1\n[swarm]\nrobots = 5\n[clock]\nrt_priority = 'high'", "rt_priority = 'high'"),
        ("schema = 1\n[swarm]\nrobots = 5\ntask = 'sort'", "swarm.task = 'sort'"),
        ("schema = 1\n[swarm]\nrobots = 5\n[network]\nmode = 'mesh'", "network: mode 'mesh'"),
        (
            "schema = 1\n[swarm]\nrobots = 5\n[radio]\nmode = 'direct'\n[network]\nmode = 'hubs'",
            "network: mode 'hubs' needs the radio process",
        ),
        ("schema = 1\n[swarm]\nrobots = 5\n[policy]\nfile = 'no.pt'", "no such file"),
        ("schema = 1\n[swarm\nrobots = 5", "not TOML"),
        (
            "schema = 1\n[swarm]\nrobots = 5\n[[faults]]\nkind = 'melt'\nat_tick = 1\nrobots = [1]",
            "faults[0]: kind",
        ),
    ],
)
def test_a_bad_swarm_file_is_refused_naming_the_field(tmp_path, text, message):
    with pytest.raises(ConfigError) as err:
        load_spec(write(tmp_path, text))
    assert message in str(err.value) and "\n" not in str(err.value)


def test_a_missing_swarm_file_is_named(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        load_spec(tmp_path / "nope.toml")


@pytest.mark.parametrize(("delay_ms", "ticks"), [(0, 0), (30, 1), (50, 1), (50.1, 2), (100, 2)])
def test_a_delay_in_ms_is_rounded_up_to_whole_ticks_in_lockstep(tmp_path, delay_ms, ticks):
    text = f"schema = 1\n[swarm]\nrobots = 5\n[radio]\ndelay_ms = {delay_ms}"
    spec = load_spec(write(tmp_path, text))  # a tick of 50 ms
    assert spec.scenario.dt_s == 0.05 and spec.delay_in_ticks == ticks


def test_every_field_type_has_a_name_for_its_error():
    """A wrong type is refused naming what the field takes, for every field of the schema."""
    from deploy import swarmfile

    kinds = {types for section in swarmfile.FIELDS.values() for types in section.values()}
    assert kinds <= set(swarmfile._TOML_TYPES)


def test_a_realtime_delay_in_ms_is_no_delay_in_ticks(tmp_path):
    """Realtime holds each tx delay_ms; the lockstep radio's tick delay is then 0."""
    text = "schema = 1\n[swarm]\nrobots = 5\n[clock]\nmode = 'realtime'\n[radio]\ndelay_ms = 60"
    spec = load_spec(write(tmp_path, text))
    assert spec.radio_delay_ms == 60.0 and spec.delay_in_ticks == 0
