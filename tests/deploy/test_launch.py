"""A swarm of real agent processes over loopback Zenoh (slow: `make test` runs them)."""

import contextlib
import os

import numpy as np
import pytest

from agent import policy as policy_mod
from deploy.launch import launch
from sim.scenario import Scenario
from sim.spec import RunSpec

from .helpers import deviation_from_in_process, inject_live

pytestmark = pytest.mark.slow


# What Zenoh's runtimes name their threads (tokio): app-0, rx-1, ...
ZENOH_THREADS = ("app-", "net-", "acc-", "tx-", "rx-")


def processes_mentioning(text: str) -> list[int]:
    """PIDs whose command line mentions text (read-only: nothing is signalled by name)."""
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit() and int(entry) != os.getpid():
            try:
                with open(f"/proc/{entry}/cmdline", "rb") as f:
                    if text.encode() in f.read():
                        found.append(int(entry))
            except OSError:
                pass
    return found


def spec12(ticks: int, **options) -> RunSpec:
    """12 robots in 3 groups, seed 3, the shipped 2D policy."""
    return RunSpec(Scenario(12, 3), ticks, str(policy_mod.shipped_path(2)), seed=3, **options)


def realtime20(robots: int, groups: int, ticks: int, seed: int, **options) -> RunSpec:
    """A realtime run at 20 Hz (dt 0.05 s) with the shipped 2D policy."""
    from dataclasses import replace

    sc = replace(Scenario(robots, groups), dt_s=1 / 20)
    pol = str(policy_mod.shipped_path(2))
    return RunSpec(sc, ticks, pol, seed=seed, clock="realtime", **options)


class AgentLinks:
    """A launch's on_poll: the TCP sockets of each agent process, every 0.1 s of the run."""

    def __init__(self) -> None:
        self.of: dict[int, list[list]] = {}  # agent pid -> its samples
        self.zenoh_threads: dict[int, set[str]] = {}  # agent pid -> its Zenoh threads' names

    def __call__(self, group) -> None:
        import psutil

        if "agents" not in group.procs:
            return
        with contextlib.suppress(psutil.Error):
            for agent in psutil.Process(group.procs["agents"].pid).children():
                with contextlib.suppress(psutil.Error, OSError):
                    self.of.setdefault(agent.pid, []).append(agent.net_connections(kind="tcp"))
                    names = self.zenoh_threads.setdefault(agent.pid, set())
                    for thread in agent.threads():
                        with open(f"/proc/{agent.pid}/task/{thread.id}/comm") as f:
                            name = f.read().strip()
                        if name.startswith(ZENOH_THREADS):
                            names.add(name)


@pytest.fixture(scope="module", params=["radio/hubs", "radio/router", "direct/router"])
def run12(tmp_path_factory, request):
    radio, network = request.param.split("/")
    out = tmp_path_factory.mktemp(f"launch12-{radio}-{network}")
    spec = spec12(300, radio=radio, network=network)
    links = AgentLinks()
    return spec, out, launch(spec, out, progress=False, on_poll=links), links


def test_distributed_run_reproduces_the_in_process_rollout(run12):
    """With the radio process (on hubs and on a router) and in direct mode (agents keep the
    peers within R)."""
    spec, out, res, _ = run12
    traj = np.load(out / "trajectory.npz")["trajectory"]
    assert traj.shape == (301, 12, 2) and res["runtime"]["missed_commands"] == 0
    assert deviation_from_in_process(spec, traj) < 1e-6


def test_the_run_directory_has_the_foundation_outputs(run12):
    spec, out, res, _ = run12
    outputs = ("result.json", "metrics.png", "snapshots.png", "swarm.gif", "trajectory.npz")
    for name in (*outputs, "spec.json", "swarm.toml"):
        assert (out / name).is_file()
    from deploy.swarmfile import load_spec

    assert load_spec(out / "swarm.toml") == spec  # the same run again, as a swarm file
    assert res["result"]["schema"] == 1 and res["result"]["config"]["clock"] == "lockstep"
    assert res["result"]["config"]["network"] == spec.network


def test_each_agent_links_to_the_hubs_or_the_router_and_listens_on_nothing(run12):
    """On loopback only. With hubs an agent holds one link to each of the sim server, the
    coordinator and the radio (the endpoints in network.json); on a router one link to it."""
    import json

    spec, out, _, links = run12
    net = json.loads((out / "network.json").read_text())
    if spec.network == "hubs":
        want = {e for e in net["agents"] if e.startswith("tcp/")}
        assert len(want) == 3
    else:
        want = set(net["router"])
    assert len(links.of) == 12
    for samples in links.of.values():
        linked = []
        for conns in samples:
            assert not [c for c in conns if c.status == "LISTEN"]
            assert {c.laddr.ip for c in conns} <= {"127.0.0.1"}
            up = [c for c in conns if c.status == "ESTABLISHED"]
            linked.append({f"tcp/{c.raddr.ip}:{c.raddr.port}" for c in up})
        assert all(peers <= want for peers in linked) and want in linked


def test_each_agent_runs_zenoh_on_one_runtime_thread(run12):
    """The launcher's AGENT_ZENOH_RUNTIME: Zenoh's receiving, sending, accepting and
    networking runtimes are handed over to the app runtime (no rx-, tx-, acc-, net- threads:
    the hubs have them all). Its threads are app-0, the one worker, and those tokio starts
    for blocking tasks (connecting), idle once the links are up."""
    _, _, _, links = run12
    assert len(links.zenoh_threads) == 12
    for names in links.zenoh_threads.values():
        assert "app-0" in names and {n.split("-")[0] for n in names} == {"app"}


def test_no_process_of_the_run_is_left(run12):
    _, out, _, _ = run12
    assert processes_mentioning(str(out / "spec.json")) == []


def test_a_killed_agent_brakes_and_the_swarm_carries_on(tmp_path):
    faults = ({"kind": "kill", "at_tick": 40, "robots": [2]},)
    spec = RunSpec(
        Scenario(6, 2), 120, str(policy_mod.shipped_path(2)), seed=5, wait_s=5.0, faults=faults
    )
    res = launch(spec, tmp_path, progress=False)
    traj = np.load(tmp_path / "trajectory.npz")["trajectory"]
    assert res["runtime"]["ticks"] == 120  # the run did not hang on the dead agent
    # Robot 2's commands are missing from tick 40 on (a few rounds may wait out the deadline
    # before the liveliness token is gone); the others kept commanding.
    assert 80 <= res["runtime"]["missed_commands"] <= 80 + 6
    step = np.linalg.norm(np.diff(traj[:, 2], axis=0), axis=1)
    assert step[-20:].max() < 1e-6  # braked to a standstill
    others = [0, 1, 3, 4, 5]
    assert np.linalg.norm(traj[120, others] - traj[40, others], axis=-1).max() > 0.05  # moving on
    assert processes_mentioning(str(tmp_path / "spec.json")) == []


def test_an_agent_that_crashes_is_reported_and_nothing_is_left(tmp_path):
    """Not a fault of the plan: an agent process dies by SIGKILL mid-run (as the OOM killer
    would). The run goes on without it, and the launch reports the agents' failure."""
    import signal
    import time

    import psutil

    # Realtime, so that the run lasts a known time: 10 s after its start-up. The start-up takes
    # 2 s on a quiet machine and over 6 s on a slow one, so the kill waits for all six agents to
    # have been up 4 s (a kill before robot 0 had joined made the sim server give up on it).
    spec = realtime20(6, 2, 200, seed=5)
    killed: list[int] = []
    all_up: list[float] = []

    def crash_one(group) -> None:
        if killed:
            return
        with contextlib.suppress(psutil.Error, KeyError):
            children = psutil.Process(group.procs["agents"].pid).children()
            if len(children) == 6 and not all_up:
                all_up.append(time.monotonic())
            if all_up and time.monotonic() - all_up[0] >= 4.0:  # once, mid-run
                os.kill(children[0].pid, signal.SIGKILL)  # by its PID
                killed.append(children[0].pid)

    res = launch(spec, tmp_path, progress=False, plots=False, on_poll=crash_one)
    assert killed, "the run ended before an agent could be killed"
    rt = res["runtime"]
    assert rt["ticks"] == 200 and rt["missed_commands"] > 0
    assert rt["failed_processes"] == {"agents": 1}
    assert processes_mentioning(str(tmp_path / "spec.json")) == []


def test_a_bad_fault_plan_is_refused_naming_the_field():
    from agent.errors import ConfigError

    with pytest.raises(ConfigError, match=r"faults\[0\]: robots"):
        RunSpec(Scenario(6, 2), 10, "p.pt", faults=({"kind": "kill", "at_tick": 1, "robots": [9]},))


def test_a_lossy_delayed_radio_still_segregates_and_counts_its_losses(tmp_path):
    # Under 30% loss and a tick of delay, whether 12 robots segregate within 500 ticks depends
    # on the draws (seed and tick decide them): with this seed at tick 380. The rates over
    # seeds are docs/robustness.md's.
    spec = spec12(500, radio_delay_ticks=1, radio_loss=0.3, radio_seed=7)
    res = launch(spec, tmp_path, progress=False, plots=False)
    radio = res["runtime"]["radio"]
    assert 0.25 < radio["lost"] / (radio["lost"] + radio["delivered"]) < 0.35
    assert res["result"]["summary"]["success_rate"] == 1.0
    assert res["result"]["config"]["radio"]["delay_ticks"] == 1


def test_velocity_from_the_kalman_filter_still_reaches_the_task(tmp_path):
    spec = spec12(500, estimator="kalman", mocap_noise_m=0.002)
    res = launch(spec, tmp_path, progress=False, plots=False)
    assert res["result"]["summary"]["success_rate"] == 1.0
    assert res["runtime"]["missed_commands"] == 0


def test_a_run_on_real_time_priorities_reproduces_the_rollout(tmp_path):
    """rt_priority puts every process of the run (each agent too) on SCHED_FIFO, not the
    launcher, and the sim server's loop one above; lockstep gives the same trajectory whatever
    the scheduling."""
    import psutil

    from tests.deploy.test_priority import fifo_allowed

    if not fifo_allowed():
        pytest.skip("no right to SCHED_FIFO here")
    main_of: dict[int, tuple[int, int]] = {}  # process -> its main thread's (policy, priority)
    zenoh_threads: set[tuple[int, int]] = set()  # those of Zenoh's threads, in every process
    sim_server: list[int] = []

    def policies(group) -> None:
        sim_server[:] = [group.procs["sim-server"].pid] if "sim-server" in group.procs else []
        for proc in group.procs.values():
            with contextlib.suppress(psutil.Error, OSError):
                for p in [psutil.Process(proc.pid), *psutil.Process(proc.pid).children()]:
                    for thread in p.threads():  # Linux schedules each thread by itself
                        got = (os.sched_getscheduler(thread.id), os.sched_getparam(thread.id))
                        got = (got[0], got[1].sched_priority)
                        if thread.id == p.pid:
                            main_of[p.pid] = got
                        with open(f"/proc/{p.pid}/task/{thread.id}/comm") as f:
                            if f.read().startswith(ZENOH_THREADS):
                                zenoh_threads.add(got)

    spec = spec12(150, rt_priority=7)
    res = launch(spec, tmp_path, progress=False, plots=False, on_poll=policies)
    traj = np.load(tmp_path / "trajectory.npz")["trajectory"]
    assert deviation_from_in_process(spec, traj) < 1e-6
    assert res["runtime"]["missed_commands"] == 0 and res["result"]["config"]["rt_priority"] == 7
    assert len(main_of) >= 4 + 12  # sim server, coordinator, radio, fork server, agents
    assert main_of.pop(sim_server[0]) == (os.SCHED_FIFO, 8)  # the clock, one above
    assert set(main_of.values()) == {(os.SCHED_FIFO, 7)}
    assert zenoh_threads == {(os.SCHED_FIFO, 7)}  # the sim server's too
    assert os.sched_getscheduler(0) == os.SCHED_OTHER
    assert processes_mentioning(str(tmp_path / "spec.json")) == []


@pytest.mark.parametrize("radio", ["radio", "direct"])
def test_a_realtime_run_holds_its_rate_and_measures_staleness(tmp_path, radio):
    """With the radio process, and in direct mode (each agent hears tx/* itself, as on a real
    network): both step with their peers' messages and segregate."""

    # Seed 4: the in-process rollout segregates by step 121 (seed 3 only by step 422, so a
    # 300-tick realtime run of it segregated or not by the luck of its timing).
    spec = realtime20(8, 2, 300, seed=4, radio=radio)
    res = launch(spec, tmp_path, progress=False, plots=False)
    rt = res["runtime"]
    assert rt["ticks"] == 300 and abs(rt["ticks_per_s"] - 20.0) < 1.0
    # 300 steps, as in lockstep: the pose after the last one is published too, so each robot's
    # last command (for tick 299) is taken, not the stop command it sends as it shuts down.
    assert np.load(tmp_path / "trajectory.npz")["trajectory"].shape == (301, 8, 2)
    assert rt["last_command_tick"] == [299] * 8
    # On time, and at worst a period late: the target of a p99 under 20% of the period is
    # the benchmark's (benchmarks/runtime_speed.py). Here, on a shared 2-core host under the
    # normal scheduler, it reached 10.7 ms in 1 of 8 runs (0.3-5.8 ms in the others); the
    # worst ticks of two later runs (sim_late_worst) lay all through the run.
    assert rt["sim_late_ms_p50"] < 5.0 and rt["sim_late_ms_p99"] < 50.0
    assert len(rt["sim_late_worst"]) == 5 and rt["sim_late_worst"][0][1] >= rt["sim_late_ms_p99"]
    assert 0 < rt["peer_age_ms_p50"] < rt["peer_age_ms_p99"] <= 150.0  # ≤ max_peer_age_ticks
    assert rt["peers_per_step_p50"] >= 3  # 8 robots starting close together: most in range
    assert 0 < rt["mocap_to_cmd_ms_p50"] < 50.0
    assert 0 < rt["pose_arrival_ms_p50"] <= rt["wake_after_pose_ms_p50"]
    with np.load(tmp_path / "agents" / "0.npz") as agent0:  # the first second is warm-up
        assert 274 <= len(agent0["mocap_to_cmd_ms"]) <= 281  # of 299 poses at 20 Hz
    assert res["result"]["config"]["clock"] == "realtime"
    assert res["result"]["summary"]["success_rate"] == 1.0
    assert processes_mentioning(str(tmp_path / "spec.json")) == []


def test_a_realtime_run_misses_no_command_as_it_starts(tmp_path):
    """Every robot's first command reaches the sim server before the next tick. Each agent's
    first step used to cost tens of milliseconds where the others cost a fraction of one (the
    first call of the compiled step and the message code in a forked process): at 16 robots on
    2 cores, 10-12 commands were missed at ticks 1-2 in each of 5 runs. The fork server now
    warms the agent's code up once before it forks (agent.loop.warm_up): none missed in 5
    runs. A host that stalls makes robots miss commands at any tick, the first ones too (in CI
    once: 5 at tick 0 and 21 more at ticks 6-12, the sim server's tick 19 ms late); such a run
    says nothing of the start-up, and the run is made again, at most 3 times."""
    for attempt in range(3):
        out = tmp_path / f"run{attempt}"
        res = launch(realtime20(16, 4, 40, seed=2), out, progress=False, plots=False)
        rt = res["runtime"]
        assert rt["ticks"] == 40 and len(rt["last_command_tick"]) == 16
        at_start = [(tick, robot) for tick, robot in rt["missed_first"] if tick <= 2]
        if rt["missed_commands"] == len(at_start):  # none missed after the start: a quiet host
            break
    else:
        pytest.fail(f"the host stalled in each of 3 runs; the last missed {rt['missed_first']}")
    assert len(at_start) <= 1, at_start  # one, for a host that stalls just then


def test_a_realtime_robot_without_mocap_comes_to_a_standstill(tmp_path):
    """Robot 2's poses stop for 60 ticks while it moves at about 1.5 m/s: its agent brakes
    blind, the robot stands still until its poses come back, and then it moves on. The
    watchdog used to brake from the last velocity measured every period: the robot slowed to
    0.5 m/s and then sped up again, to 2.7 m/s by the dropout's end."""
    faults = ({"kind": "mocap_dropout", "at_tick": 30, "until_tick": 90, "robots": [2]},)
    res = launch(realtime20(8, 2, 120, seed=4, faults=faults), tmp_path, progress=False)
    dt = 1 / 20
    traj = np.load(tmp_path / "trajectory.npz")["trajectory"][:, 2]
    speed = np.linalg.norm(np.diff(traj, axis=0), axis=1) / dt
    assert speed[25:30].min() > 0.3  # moving when its poses stop
    # Stopped: from 1.5 m/s at 1 m/s² that is 30 periods, plus the watchdog's 3 (in 4 runs it
    # stood from tick 60-67 on).
    assert speed[72:88].max() < 0.01
    assert speed[100:].max() > 0.1  # and back under control
    assert res["runtime"]["missed_by_robot"][2] >= 20  # its agent said nothing once it stood


@pytest.mark.parametrize(
    "delay",
    [
        {"radio_delay_ms": 60.0},
        {"faults": ({"kind": "radio_delay", "at_tick": 0, "until_tick": 300, "ticks": 1},)},
    ],
    ids=["delay_ms", "fault"],
)
def test_a_realtime_radio_delay_ages_the_peer_messages(tmp_path, delay):
    """A 60 ms delay at 20 Hz (or a radio_delay fault of 1 tick: 50 ms): each tx reaches the
    peers after their next pose, so it is used a period later than without (peer age p50
    about 100 ms against 49 measured without; 30 ms changed nothing, the tx still came before
    the next pose), and the swarm still segregates."""

    spec = realtime20(8, 2, 300, seed=4, **delay)
    res = launch(spec, tmp_path, progress=False, plots=False)
    rt = res["runtime"]
    assert 80.0 <= rt["peer_age_ms_p50"] <= 130.0 and rt["peer_age_ms_p99"] <= 150.0
    assert res["result"]["config"]["radio"]["delay_ms"] == delay.get("radio_delay_ms", 0.0)
    assert res["result"]["summary"]["success_rate"] == 1.0
    assert processes_mentioning(str(tmp_path / "spec.json")) == []


def test_realtime_needs_the_matching_integration_step():
    from agent.errors import ConfigError

    with pytest.raises(ConfigError, match=r"needs dt_s = 0\.02"):
        RunSpec(Scenario(8, 2), 10, "p.pt", clock="realtime", rate_hz=50.0)


def test_the_swarm_survives_every_kind_of_fault_and_the_run_records_them(tmp_path):
    """Restart (the agent rejoins with empty blocks), freeze (alive but silent: its first
    silent round waits out the deadline, the next ones do not wait for it), partition that
    heals, mocap dropout (the robot brakes and resumes), a clock stall: the swarm still
    segregates, and result.json says what happened."""
    faults = (
        {"kind": "restart", "at_tick": 100, "until_tick": 130, "robots": [4]},
        {"kind": "freeze", "at_tick": 150, "until_tick": 170, "robots": [5]},
        {
            "kind": "radio_partition",
            "at_tick": 200,
            "until_tick": 260,
            "robots": [0, 1, 2, 3, 4, 5],
        },
        {"kind": "mocap_dropout", "at_tick": 300, "until_tick": 320, "robots": [2]},
        {"kind": "clock_stall", "at_tick": 350, "stall_s": 0.5},
    )
    spec = spec12(800, wait_s=0.3, faults=faults)  # the last fault at 350, then time to settle
    res = launch(spec, tmp_path, progress=False, plots=False)
    rt = res["runtime"]
    missed = rt["missed_by_robot"]
    assert 28 <= missed[4] <= 32  # down from 100 to 130, then back
    assert 18 <= missed[5] <= 21 and 18 <= missed[2] <= 21  # frozen; pose-less (brakes)
    assert sum(missed) - missed[2] - missed[4] - missed[5] <= 3  # the others kept going
    # A silent robot costs one deadline, not one a round: 3 rounds waited theirs out (38 when
    # every round waited for the frozen and the pose-less robot, 29 s of wall time against 20).
    assert rt["rounds_at_deadline"] <= 6 and rt["radio"]["waited_out"] <= 6  # 2-3 and 2
    assert all(t == 799 for t in rt["last_command_tick"])  # everyone commands at the end
    assert rt["radio"]["lost"] > 0  # the partition cut links
    traj = np.load(tmp_path / "trajectory.npz")["trajectory"]
    step = np.linalg.norm(np.diff(traj[:, 2], axis=0), axis=1)
    assert step[310:320].max() < step[295:300].max()  # robot 2 braked without its pose
    assert res["result"]["summary"]["success_rate"] == 1.0
    kinds = [f["kind"] for f in res["result"]["config"]["faults"]]
    assert kinds == ["restart", "freeze", "radio_partition", "mocap_dropout", "clock_stall"]
    assert processes_mentioning(str(tmp_path / "spec.json")) == []


def test_a_fault_injected_live_takes_effect_and_is_recorded(tmp_path):
    """`zenswarm fault` while the swarm runs: the sim server answers with the fault placed at
    its next tick, the coordinator drops robot 2's poses for 30 ticks, and result.json lists it;
    a request it cannot honour gets a one-line error."""
    answers: list = []
    inject = inject_live(
        answers,
        [["mocap_dropout", "--robots", "2", "--for-ticks", "30"], ["radio_loss", "--rate", "1.5"]],
        delay_s=0.0,
        after_ticks=20,  # into the run
    )
    # A request takes 0.5-1.5 s; this run makes 25 ticks/s on a slow host (the dropout came
    # at tick 56), about 100 on a fast one.
    spec = spec12(400, wait_s=0.5)
    res = launch(spec, tmp_path, progress=False, plots=False, on_poll=inject)
    ok, bad = answers[1], answers[2]
    assert ok.returncode == 0 and '"kind": "mocap_dropout"' in ok.stdout, ok.stderr
    assert bad.returncode == 2 and "rate 1.5 must be a rate in [0, 1)" in bad.stderr
    (live,) = [f for f in res["result"]["config"]["faults"] if f["kind"] == "mocap_dropout"]
    assert live["until_tick"] - live["at_tick"] == 30 and live["robots"] == [2]
    assert 28 <= res["runtime"]["missed_by_robot"][2] <= 31
    assert sum(res["runtime"]["missed_by_robot"]) - res["runtime"]["missed_by_robot"][2] <= 2


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_a_kill_asked_for_while_the_run_starts_is_honoured(tmp_path, clock):
    """A fault asked for in the first second, while agents are still linking to the sim server,
    is announced before some of them can hear it; the sim server says it again once every
    robot not seen dead has commanded (round 0 in lockstep). Without that, robot 7 kept
    commanding to the end of the run (measured in lockstep: its last command at tick 399 of
    400)."""

    answers: list = []
    inject = inject_live(answers, [["kill", "--robots", "7"]], delay_s=1.0)
    # Realtime: 12 s at 20 Hz.
    spec = spec12(400, wait_s=0.5) if clock == "lockstep" else realtime20(12, 3, 240, seed=3)
    res = launch(spec, tmp_path, progress=False, plots=False, on_poll=inject)
    assert answers[1].returncode == 0, answers[1].stderr
    (kill,) = res["result"]["config"]["faults"]
    # Realtime: a command counts until it is 3 periods old, and a fault placed as the run
    # starts (at tick 1 here) reaches robot 7 once its link to the sim server is up. Its last
    # counted tick came -2 to 5 ticks after the fault's in 9 runs on this host (5 once, in CI).
    # Unhonoured, it is the run's last tick.
    assert res["runtime"]["last_command_tick"][7] < kill["at_tick"] + (
        5 if clock == "lockstep" else 9
    )
    assert res["runtime"]["last_command_tick"][0] >= spec.ticks - 2  # the others went on


@pytest.mark.parametrize("rt_priority", [0, 10])
def test_kill_and_restart_injected_live(tmp_path, rt_priority):
    """`zenswarm fault kill` and `zenswarm fault restart` while the swarm runs: the killed
    agent's process is gone and its robot stops commanding for good; the restarted robot's
    agent is a new process that rejoins 25 ticks later with empty blocks; the swarm carries
    on and no process is left. On SCHED_FIFO too: the fork server forks the restarted agent
    while the swarm runs at the same priority."""
    from tests.deploy.test_priority import fifo_allowed

    if rt_priority and not fifo_allowed():
        pytest.skip("no right to SCHED_FIFO here")
    answers: list = []
    inject = inject_live(
        answers,
        [["kill", "--robots", "7"], ["restart", "--robots", "3", "--for-ticks", "25"]],
        delay_s=0.0,
        after_ticks=20,  # into the run
        rt_priority=rt_priority,
    )
    # Each request takes 0.5-1.5 s (a new interpreter and session): at 200 ticks/s (on hubs
    # and SCHED_FIFO, a fast host) both are done and the restart is over before tick 650.
    # Measured on a slow host: the kill 21-45 ticks after tick 20, the restart 24-64 after it.
    ticks = 1200
    spec = spec12(ticks, wait_s=0.5, rt_priority=rt_priority)
    res = launch(spec, tmp_path, progress=False, plots=False, on_poll=inject)
    killed, restarted = answers[1], answers[2]
    assert killed.returncode == 0 and '"kind": "kill"' in killed.stdout, killed.stderr
    assert restarted.returncode == 0 and '"kind": "restart"' in restarted.stdout, restarted.stderr
    rt = res["runtime"]
    faults = {f["kind"]: f for f in res["result"]["config"]["faults"]}
    kill_at, restart = faults["kill"]["at_tick"], faults["restart"]
    assert restart["until_tick"] - restart["at_tick"] == 25
    assert rt["last_command_tick"][7] < kill_at + 3  # dead (at most a tick or two late)
    assert rt["missed_by_robot"][7] >= ticks - kill_at - 3
    assert 24 <= rt["missed_by_robot"][3] <= 28  # down 25 ticks, then back
    assert rt["last_command_tick"][3] == ticks - 1
    others = [r for r in range(12) if r not in (3, 7)]
    assert sum(rt["missed_by_robot"][r] for r in others) <= 3
    assert processes_mentioning(str(tmp_path / "spec.json")) == []


def test_realtime_agents_freeze_and_restart_too(tmp_path):
    """The realtime loop honours freeze (silent, its watchdog quiet) and restart (a new
    process rejoins at the fault's end); the sim server counts each robot's missing commands,
    and the radio does not hold the others' bundles back for the frozen robot."""

    faults = (
        {"kind": "freeze", "at_tick": 60, "until_tick": 100, "robots": [1]},
        {"kind": "restart", "at_tick": 120, "until_tick": 150, "robots": [2]},
    )
    spec = realtime20(8, 2, 240, seed=3, faults=faults)
    res = launch(spec, tmp_path, progress=False, plots=False)
    missed = res["runtime"]["missed_by_robot"]
    # A command counts as missing once it is 3 periods old, and every robot may miss the first
    # tick or two while its first command is on its way (on a slow host: all 8 at tick 1).
    assert 34 <= missed[1] <= 40 and 24 <= missed[2] <= 32
    listed = res["runtime"]["missed_first"]
    assert len(listed) == sum(missed)  # all of them
    assert sum(1 for t, r in listed if r not in (1, 2) and t > 3) <= 4  # the others went on
    assert res["runtime"]["last_command_tick"][2] >= 235  # back after its restart
    # The radio stops waiting for the frozen robot's tx once it has been silent 1.5 periods:
    # 6 bundle rounds of 240 waited out the window (the first ones, and the freeze's first),
    # against 42 when every round of the 40-tick freeze waited for it.
    assert res["runtime"]["radio"]["waited_out"] <= 20
    assert processes_mentioning(str(tmp_path / "spec.json")) == []


def test_the_launch_summary_names_the_faults_and_the_robots_lost(tmp_path):
    import subprocess
    import sys

    swarm = tmp_path / "swarm.toml"
    swarm.write_text(
        "schema = 1\n[swarm]\nrobots = 6\ngroups = 2\nseed = 2\n"
        "[clock]\nticks = 80\nwait_s = 2.0\n"
        '[[faults]]\nkind = "kill"\nat_tick = 30\nrobots = [3]\n'
    )
    out = tmp_path / "run"
    cli = [sys.executable, "-m", "deploy.cli", "launch", "--config", str(swarm), "--out", str(out)]
    done = subprocess.run(cli, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "faults: 1 planned, 0 live (kill) | robots lost: [3]" in done.stdout
    waited = done.stdout.split("rounds that waited out their deadline: ")[1].split()[0]
    assert int(waited) <= 1  # liveliness tells of the kill within a round of 2 s
    # The progress bar: the tick, the robots commanding (robot 3 killed), the task's metrics.
    last = done.stderr.replace("\r", "\n").strip().splitlines()[-1]
    assert "lockstep: 100%" in last and "80/80" in last, done.stderr
    assert "alive=5/6, commanding=5/6" in last and "components=" in last and "success=" in last
    assert not (out / "progress.json").exists()  # the run's own, gone once it ended well
    assert processes_mentioning(str(out / "spec.json")) == []
