"""The run spec: one JSON file the launcher writes and every process of a run reads."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from agent.errors import ConfigError
from agent.estimation import ESTIMATORS
from agent.keys import Keys
from sim.choices import BACKENDS, CLOCKS, LAB_MOCAP, MOCAP_SOURCES, NETWORKS, RADIO_MODES
from sim.faults import Plan, mocap_noise, parse
from sim.scenario import Scenario, draw_initial_positions, load_initial_positions

SPEC_SCHEMA = 1
# One agent process per robot: at most this many on one host (each takes ~15 MB of memory).
MAX_AGENTS = 1000
MAX_MOCAP_RATE_HZ = 1000.0  # the fastest mocap systems stream at several hundred frames a second
# A lockstep round's deadline [s]: below the lower bound no command makes it over loopback
# Zenoh, above the upper one a silent robot stalls the run for minutes a round.
WAIT_RANGE_S = (0.01, 60.0)
# The trajectory a run keeps in memory (ticks + 1, N, D) float64: at most this many bytes.
MAX_TRAJECTORY_BYTES = 4 << 30
MAX_SEED = 2**63 - 1


def _integer(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


@dataclass(frozen=True)
class RunSpec:
    scenario: Scenario
    ticks: int
    policy: str
    swarm: str = "default"
    seed: int = 0
    inits: str | None = None
    trial: int = 0  # which sample of the inits file
    wait_s: float = 5.0  # lockstep deadline per message round
    # Fault plan (sim/faults/), e.g. ({"kind": "kill", "at_tick": 50, "robots": [2]},);
    # parsed into self.plan.
    faults: tuple = ()
    # The simulated radio: "radio" (a radio process enforces R, delay and loss) or "direct"
    # (no radio: agents subscribe to every tx and keep the peers within R themselves).
    radio: str = "radio"
    radio_delay_ticks: int = 0  # a tx of tick t reaches its receivers at tick t + delay
    # Or the delay in ms: realtime, each tx is held that long before a bundle may carry it;
    # lockstep, it is rounded up to whole ticks (a message can only arrive at a tick).
    radio_delay_ms: float = 0.0
    radio_loss: float = 0.0  # each delivery (sender -> receiver, per tick) lost with this rate
    radio_seed: int = 0
    max_peer_age_ticks: int = 3  # an agent drops peer messages older than this
    estimator: str = "measured"  # velocity: "measured" (mocap's) or "kalman" (from positions)
    mocap_noise_m: float = 0.0  # Gaussian position noise of the coordinator's mocap [m]
    # "lockstep" (one message round per tick, reproducible) or "realtime" (every process on the
    # wall clock at rate_hz; the sim integrates dt = 1/rate_hz, so scenario.dt_s must match).
    clock: str = "lockstep"
    rate_hz: float = 20.0
    # Message authentication: a file holding the swarm key (or $ZENSWARM_SWARM_KEY_FILE /
    # $ZENSWARM_SWARM_KEY in every process's environment). None and no variable: none.
    key_file: str | None = None
    # SCHED_FIFO at this priority for every process of the run (deploy/priority.py); 0: off.
    rt_priority: int = 0
    # NETWORKS; None: "hubs" with the radio, "router" in direct mode.
    network: str | None = None
    # How an agent's command reaches its robot (BACKENDS): "zenswarm" (an acceleration on
    # cmd/<id>, the point mass) or "ros2" (a unicycle's cmd_vel, agent.ros2; its [ros2] table
    # in `ros2`).
    backend: str = "zenswarm"
    ros2: dict | None = None
    mavlink: dict | None = None  # the [mavlink] table of backend "mavlink" (agent.mavlink)
    # Where the coordinator's poses come from (MOCAP_SOURCES): "sim" (the sim server's truth)
    # or "qtm" (a Qualisys QTM RT server at mocap_host:mocap_port, its 6-DOF bodies named by
    # mocap_body with {id}; in a simulated run the sim server serves one, coordinator.qtm).
    # Port 0: the launcher picks a free one for the sim server's.
    mocap_source: str = "sim"
    mocap_host: str = "127.0.0.1"
    mocap_port: int = 0
    mocap_body: str = "tb3_{id}"
    # The mocap system's frame rate [Hz], realtime only; None: one pose a control period. A
    # whole multiple of rate_hz (QTM at 100 Hz under 20 Hz control: 5 frames a period): every
    # frame reaches the agent's estimator, and the agent steps on the first frame of each
    # period. Frames are numbered mocap_per_tick to a control tick.
    mocap_rate_hz: float | None = None
    # "motioncapture": libmotioncapture's system ("vicon", "optitrack", "qualisys", "vrpn",
    # "mock", ...) and its connect options (strings; `hostname` defaults to mocap_host).
    mocap_system: str = "vicon"
    mocap_options: dict | None = None
    # "replay": the mocap log to play (coordinator.replay).
    mocap_file: str | None = None

    def __post_init__(self) -> None:
        Keys(self.swarm)  # a name that makes valid key expressions, or an error naming it
        n = self.scenario.n_robots
        if n > MAX_AGENTS:
            raise ConfigError(
                f"swarm: robots {n} is more than one host runs ({MAX_AGENTS} agent processes)"
            )
        if not _integer(self.ticks) or self.ticks < 1:
            raise ConfigError(f"clock: ticks {self.ticks!r} must be an integer of at least 1")
        size = (self.ticks + 1) * n * self.scenario.dim * 8
        if size > MAX_TRAJECTORY_BYTES:
            raise ConfigError(
                f"clock: ticks {self.ticks} of {n} robots make a trajectory of"
                f" {size / 2**30:.1f} GiB (at most {MAX_TRAJECTORY_BYTES / 2**30:g})"
            )
        low, high = WAIT_RANGE_S
        if not _number(self.wait_s) or not low <= self.wait_s <= high:
            raise ConfigError(f"clock: wait_s {self.wait_s!r} must lie in [{low:g}, {high:g}] s")
        for name, value in (("swarm: seed", self.seed), ("radio: seed", self.radio_seed)):
            if not _integer(value) or not 0 <= value <= MAX_SEED:
                raise ConfigError(f"{name} {value!r} must be an integer in 0..2^63-1")
        if not _integer(self.trial) or self.trial < 0:
            raise ConfigError(f"swarm: trial {self.trial!r} must be an integer ≥ 0")
        age = self.max_peer_age_ticks
        if not _integer(age) or not 1 <= age <= 1000:
            raise ConfigError(f"radio: max_peer_age_ticks {age!r} must be an integer in 1..1000")
        if self.clock not in CLOCKS:
            raise ConfigError(f"clock: mode {self.clock!r} (choose from {', '.join(CLOCKS)})")
        if not 0 < self.rate_hz <= 1000:
            raise ConfigError(f"clock: rate_hz {self.rate_hz!r} must lie in (0, 1000]")
        if self.clock == "realtime":
            if abs(self.scenario.dt_s * self.rate_hz - 1.0) > 1e-9:
                raise ConfigError(
                    f"clock: realtime at {self.rate_hz:g} Hz needs dt_s = {1 / self.rate_hz:g},"
                    f" the scenario has {self.scenario.dt_s:g}"
                )
            if self.radio_delay_ticks:
                raise ConfigError("radio: delay_ticks is lockstep only; in realtime give delay_ms")
        if self.radio not in RADIO_MODES:
            raise ConfigError(f"radio: mode {self.radio!r} (choose from {', '.join(RADIO_MODES)})")
        if not isinstance(self.radio_delay_ticks, int) or self.radio_delay_ticks < 0:
            raise ConfigError(f"radio: delay_ticks {self.radio_delay_ticks!r} must be ≥ 0")
        ms = self.radio_delay_ms
        if isinstance(ms, bool) or not isinstance(ms, int | float) or not 0.0 <= ms < math.inf:
            raise ConfigError(f"radio: delay_ms {ms!r} must be a number ≥ 0")
        if ms and self.radio_delay_ticks:
            raise ConfigError("radio: give delay_ticks or delay_ms, not both")
        if not 0.0 <= self.radio_loss < 1.0:
            raise ConfigError(f"radio: loss {self.radio_loss!r} must lie in [0, 1)")
        if self.radio == "direct" and (self.radio_delay_ticks or ms or self.radio_loss):
            raise ConfigError("radio: delay and loss need the radio process (mode 'radio')")
        if self.delay_in_ticks > self.max_peer_age_ticks:  # lockstep (0 in realtime)
            given = (
                f"delay_ms {ms:g} ({self.delay_in_ticks} ticks)"
                if ms
                else f"delay_ticks {self.radio_delay_ticks}"
            )
            raise ConfigError(
                f"radio: {given} exceeds max_peer_age_ticks {self.max_peer_age_ticks}: every"
                " message would be dropped as too old"
            )
        if self.clock == "realtime" and ms >= 1e3 * self.max_peer_age_ticks / self.rate_hz:
            raise ConfigError(
                f"radio: delay_ms {ms:g} is not below max_peer_age_ticks"
                f" {self.max_peer_age_ticks} periods at {self.rate_hz:g} Hz: every message would"
                " be dropped as too old"
            )
        if self.estimator not in ESTIMATORS:
            raise ConfigError(
                f"estimator: {self.estimator!r} (choose from {', '.join(ESTIMATORS)})"
            )
        noise = self.mocap_noise_m
        if not _number(noise) or not 0.0 <= noise <= mocap_noise.MAX_NOISE_M:
            raise ConfigError(
                f"mocap: noise_m {noise!r} must lie in [0, {mocap_noise.MAX_NOISE_M:g}] m"
            )
        rt = self.rt_priority
        if isinstance(rt, bool) or not isinstance(rt, int) or not 0 <= rt <= 98:
            # 99 is the kernel's top; the sim server's loop runs one above the rest
            raise ConfigError(f"clock: rt_priority {rt!r} must be an integer in 0..98 (0: off)")
        if self.network is None:
            object.__setattr__(self, "network", "hubs" if self.radio == "radio" else "router")
        if self.network not in NETWORKS:
            raise ConfigError(f"network: mode {self.network!r} (choose from {', '.join(NETWORKS)})")
        if self.network == "hubs" and self.radio == "direct":
            raise ConfigError(
                "network: mode 'hubs' needs the radio process; in direct mode the agents hear"
                " each other, which takes the router (network mode 'router')"
            )
        self._check_backend()
        self._check_mocap()
        object.__setattr__(self, "plan", Plan(parse(self.faults, self.scenario.n_robots)))

    def _check_backend(self) -> None:
        model = self.scenario.dynamics
        if self.backend not in BACKENDS:
            raise ConfigError(
                f"robot: backend {self.backend!r} (choose from {', '.join(BACKENDS)})"
            )
        if (model == "unicycle") != (self.backend == "ros2") or (
            self.backend == "mavlink" and model != "quadrotor"
        ):
            raise ConfigError(
                f"robot: backend {self.backend!r} with model {model!r}: a unicycle is driven"
                " through its cmd_vel (backend 'ros2'), a quadrotor through its autopilot"
                " (backend 'mavlink') or by its acceleration, a point mass by its acceleration"
                " (backend 'zenswarm')"
            )
        if self.backend != "mavlink" and self.mavlink is not None:
            raise ConfigError("mavlink: a [mavlink] table needs robot.backend = 'mavlink'")
        if self.backend == "mavlink":
            self.mavlink_config  # noqa: B018 (the table's own checks)
            if self.estimator != "measured":
                raise ConfigError(
                    f"estimator: {self.estimator!r} with MAVLink (a drone's velocity is its"
                    " agent's setpoint's)"
                )
        if self.backend != "ros2":
            if self.ros2 is not None:
                raise ConfigError("ros2: a [ros2] table needs robot.backend = 'ros2'")
            return
        config = self.ros2_config
        if self.estimator != "measured":
            raise ConfigError(
                f"estimator: {self.estimator!r} with a unicycle (its velocity is its command's)"
            )
        if self.clock == "lockstep" and config.keys == "bridge" and not config.is_stamped:
            raise ConfigError(
                f"ros2: keys 'bridge' with {config.distro}'s unstamped Twist carry no time, and a"
                " lockstep round needs one (use keys 'rmw_zenoh' or stamped = true)"
            )

    def _check_mocap(self) -> None:
        if self.mocap_source not in MOCAP_SOURCES:
            raise ConfigError(
                f"mocap: source {self.mocap_source!r} (choose from {', '.join(MOCAP_SOURCES)})"
            )
        port = self.mocap_port
        if not _integer(port) or not 0 <= port <= 65535:
            raise ConfigError(f"mocap: port {port!r} must be an integer in 0..65535")
        if self.mocap_source != "sim":
            if self.estimator != "kalman" and self.scenario.dynamics == "point_mass":
                raise ConfigError(
                    f"mocap: source {self.mocap_source!r} gives poses without velocity: a point"
                    " mass needs estimator 'kalman'"
                )
            names = self.body_names()
            if len(set(names)) != len(names):
                raise ConfigError(f"mocap: body {self.mocap_body!r} names two robots alike")
        self._check_mocap_rate()
        if not isinstance(self.mocap_system, str) or not self.mocap_system:
            raise ConfigError(f"mocap: system {self.mocap_system!r} must name a mocap system")
        options = self.mocap_options
        if options is not None and (
            not isinstance(options, dict)
            or not all(isinstance(k, str) and isinstance(v, str) for k, v in options.items())
        ):
            raise ConfigError(f"mocap: options {options!r} must be a table of strings")
        if self.mocap_source == "replay" and not self.mocap_file:
            raise ConfigError("mocap: source 'replay' needs the log to play (mocap.file)")

    def mocap_options_for_connect(self) -> dict[str, str]:
        """libmotioncapture's connect options: mocap_options, hostname from mocap_host."""
        return {"hostname": self.mocap_host, **(self.mocap_options or {})}

    def _check_mocap_rate(self) -> None:
        rate = self.mocap_rate_hz
        if rate is None:
            return
        if not _number(rate) or not 0 < rate <= MAX_MOCAP_RATE_HZ:
            raise ConfigError(f"mocap: rate_hz {rate!r} must lie in (0, {MAX_MOCAP_RATE_HZ:g}] Hz")
        if self.clock != "realtime" and rate != self.rate_hz:
            raise ConfigError(
                f"mocap: rate_hz {rate:g} is realtime only (lockstep takes one pose a tick)"
            )
        ratio = rate / self.rate_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ConfigError(
                f"mocap: rate_hz {rate:g} must be a whole multiple of clock.rate_hz"
                f" {self.rate_hz:g} (frames a control period: {ratio:.3g})"
            )
        if round(ratio) > 1 and self.mocap_source == "sim":
            raise ConfigError(
                f"mocap: rate_hz {rate:g} needs a mocap system of its own (source"
                f" {', '.join(map(repr, LAB_MOCAP))}); the 'sim' source gives one pose a control"
                " period"
            )

    @property
    def mocap_per_tick(self) -> int:
        """Mocap frames a control period (1 unless mocap_rate_hz says more)."""
        return 1 if self.mocap_rate_hz is None else round(self.mocap_rate_hz / self.rate_hz)

    def body_names(self) -> list[str]:
        """Each robot's rigid-body name in the mocap system."""
        try:
            return [self.mocap_body.format(id=i) for i in range(self.scenario.n_robots)]
        except (KeyError, IndexError, ValueError, AttributeError) as exc:
            raise ConfigError(
                f"mocap: body {self.mocap_body!r} is not a template with {{id}} ({exc})"
            ) from None

    @property
    def ros2_config(self):
        """The [ros2] table as an agent.ros2.Ros2Config (defaults where it is silent)."""
        from agent.ros2 import Ros2Config

        return Ros2Config.from_table(self.ros2 or {})

    @property
    def mavlink_config(self):
        """The [mavlink] table as an agent.mavlink.MavlinkConfig (defaults where it is silent)."""
        from agent.mavlink import MavlinkConfig

        return MavlinkConfig.from_table(self.mavlink or {})

    @property
    def truth_ticks(self) -> int:
        """How many poses the sim server publishes (ticks 0 .. truth_ticks − 1), and so how many
        the coordinator forwards and each agent steps on: `ticks` in lockstep, where the pose
        after the last step is only recorded; `ticks + 1` in realtime, where the sim server
        takes each robot's newest command, so the pose after the last step goes out too. Each
        robot's last command then answers a pose no step takes, and the stop command it sends
        as it shuts down comes after the run's last step instead of standing in for it."""
        return self.ticks + (self.clock == "realtime")

    @property
    def delay_in_ticks(self) -> int:
        """The lockstep radio's delay in ticks, delay_ms rounded up to whole ticks; 0 in
        realtime (where the radio holds each tx delay_ms instead)."""
        if self.clock != "lockstep":
            return 0
        if not self.radio_delay_ms:
            return self.radio_delay_ticks
        return math.ceil(self.radio_delay_ms / (1e3 * self.scenario.dt_s) - 1e-9)

    def initial_positions(self) -> np.ndarray:
        """(N, D) initial positions of this run."""
        if self.inits:
            return load_initial_positions(self.inits, self.scenario, self.trial + 1)[self.trial]
        return draw_initial_positions(self.scenario, 1, self.seed)[0]

    def save(self, path: Path) -> Path:
        doc = asdict(self)
        doc["scenario"]["task"] = self.scenario.task.value
        path.write_text(json.dumps({"schema": SPEC_SCHEMA, **doc}, indent=1))
        return path

    @classmethod
    def load(cls, path: Path) -> RunSpec:
        try:
            doc = json.loads(Path(path).read_text())
        except (OSError, ValueError) as exc:
            raise ConfigError(f"spec: cannot read {str(path)!r} ({exc})") from None
        if doc.pop("schema", None) != SPEC_SCHEMA:
            raise ConfigError(f"spec: {str(path)!r} is not a schema {SPEC_SCHEMA} run spec")
        sc = doc.pop("scenario")
        if sc.get("goal") is not None:
            sc["goal"] = tuple(sc["goal"])
        sc["robot"] = dict(sc.get("robot", ()))
        doc["faults"] = tuple(doc.get("faults", ()))
        return cls(scenario=Scenario(**sc), **doc)
