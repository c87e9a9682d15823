"""`zenswarm sim` and `zenswarm demo`: outputs a user relies on, and one-line errors."""

import json
import subprocess
import sys

import numpy as np
import pytest

from deploy.cli import main


def test_sim_writes_result_and_pictures(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["sim", "--robots", "12", "--groups", "3", "--trials", "3", "--steps", "60"]
    assert main([*argv, "--every", "20", "--out", str(out), "--quiet"]) == 0
    doc = json.loads((out / "result.json").read_text())
    assert doc["schema"] == 1 and doc["controller"] == "centralized"
    assert doc["config"]["scenario"]["n_robots"] == 12
    assert doc["curves"]["step"] == [0, 20, 40, 60]
    assert len(doc["trials"]) == 3
    for key in ("intersection", "clusters", "components", "r_avg_same", "r_avg_diff"):
        assert key in doc["summary"]["final"]
        assert len(doc["curves"][f"{key}_lo"]) == 4
    for name in ("metrics.png", "snapshots.png"):
        assert (out / name).read_bytes()[:4] == b"\x89PNG"
    assert "success" in capsys.readouterr().out


def test_sim_takes_the_first_trials_of_an_init_file(tmp_path):
    rng = np.random.default_rng(0)
    inits = tmp_path / "inits.npy"
    np.save(inits, rng.uniform(-3, 3, size=(5, 3, 8)))  # (S, D, N): 3D, 8 robots
    out = tmp_path / "run"
    argv = ["sim", "--inits", str(inits), "--dim", "3", "--groups", "2", "--trials", "4"]
    assert main([*argv, "--steps", "10", "--out", str(out), "--quiet"]) == 0
    doc = json.loads((out / "result.json").read_text())
    assert doc["config"]["scenario"]["n_robots"] == 8 and len(doc["trials"]) == 4


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["sim", "--robots", "3", "--groups", "5"], "robots: 3"),
        (["sim", "--controller", "magic"], "'magic'"),
        (["sim", "--radius", "-2"], "radius_m: -2.0"),
        (["sim", "--robots", "ten"], "'ten'"),
        (["sim", "--inits", "/nonexistent/x.npy"], "/nonexistent/x.npy"),
        (["sim", "--precision", "float32"], "precision: float32 is for --controller gnn"),
        (["sim", "--controller", "gnn", "--precision", "half"], "'half'"),
        (["sim", "--model", "hovercraft"], "'hovercraft'"),
        (["sim", "--offset-m", "0.2"], "offset-m: 0.2 given, but --model is point_mass"),
        (["sim", "--model", "unicycle", "--offset-m", "0"], "robot.offset_m: 0.0 must be"),
        (["sim", "--model", "unicycle", "--dim", "3"], "dim: 3 is not a unicycle"),
    ],
)
def test_bad_flags_exit_nonzero_with_one_line(argv, needle):
    proc = subprocess.run(
        [sys.executable, "-m", "deploy.cli", *argv, "--quiet"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert needle in lines[0] and "Traceback" not in proc.stderr


def test_nan_in_an_init_file_is_refused(tmp_path, capsys):
    arr = np.zeros((2, 2, 6))
    arr[1, 0, 3] = np.nan
    np.save(tmp_path / "nan.npy", arr)
    assert main(["sim", "--inits", str(tmp_path / "nan.npy"), "--groups", "2", "--quiet"]) == 2
    assert "sample 1 contains NaN" in capsys.readouterr().err


@pytest.fixture
def policy_2d(tmp_path):
    from agent import policy
    from sim.train import RECIPES, manifest_for

    return policy.export(policy.build(2), manifest_for(RECIPES["paper"], {}), tmp_path / "p.pt")


def test_sim_runs_the_gnn_controller_from_a_policy_file(tmp_path, policy_2d):
    out = tmp_path / "run"
    argv = ["sim", "--controller", "gnn", "--policy", str(policy_2d), "--robots", "10"]
    assert (
        main(
            [*argv, "--groups", "2", "--trials", "2", "--steps", "40", "--out", str(out), "--quiet"]
        )
        == 0
    )
    doc = json.loads((out / "result.json").read_text())
    assert doc["controller"] == "gnn" and doc["config"]["policy"] == str(policy_2d)


def test_sim_runs_the_gnn_in_float32_and_says_so(tmp_path, policy_2d):
    out = tmp_path / "run"
    argv = ["sim", "--controller", "gnn", "--policy", str(policy_2d), "--precision", "float32"]
    assert main([*argv, "--trials", "2", "--steps", "40", "--out", str(out), "--quiet"]) == 0
    assert json.loads((out / "result.json").read_text())["config"]["precision"] == "float32"


def test_policy_of_the_wrong_dimension_is_refused_in_one_line(policy_2d, capsys):
    argv = ["sim", "--controller", "gnn", "--policy", str(policy_2d), "--dim", "3", "--quiet"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "dim" in err[0] and "policy" in err[0]


def test_policy_flag_without_gnn_is_refused(policy_2d, capsys):
    assert main(["sim", "--policy", str(policy_2d), "--quiet"]) == 2
    assert "--controller is centralized" in capsys.readouterr().err


def test_eval_writes_a_report_for_every_controller(tmp_path, policy_2d, paper_inits):
    out = tmp_path / "eval"
    argv = ["eval", "--out", str(out), "--trials", "2", "--steps-2d", "60"]
    argv += ["--policy-2d", str(policy_2d), "--inits", str(paper_inits)]
    assert main([*argv, "--only", "2D (10,2)"]) == 0
    doc = json.loads((out / "results.json").read_text())
    assert {r["controller"] for r in doc["results"]} == {"centralized", "local", "gnn"}
    report = (out / "report.md").read_text()
    assert "segregation 2D (10,2)" in report and "gnn success" in report
    assert len(list((out / "plots").glob("*.png"))) == 3
    merged = tmp_path / "merged"
    assert main(["eval", "--merge", str(out), str(out), "--out", str(merged)]) == 0
    # The same directory twice: its rows replace themselves, one row per experiment/controller.
    assert len(json.loads((merged / "results.json").read_text())["results"]) == 3


def test_eval_of_the_settings_suite_writes_its_table_and_heat_map(tmp_path, policy_2d):
    out = tmp_path / "settings"
    argv = ["eval", "--suite", "settings", "--out", str(out), "--trials", "1"]
    argv += ["--steps-2d", "20", "--policy-2d", str(policy_2d), "--only", "2D (20,5) d=3/5"]
    assert main([*argv, "--controllers", "gnn", "centralized"]) == 0
    rows = json.loads((out / "results.json").read_text())["results"]
    assert {(r["radius_m"], r["d_same_m"], r["d_diff_m"]) for r in rows} == {
        (r, 3.0, 5.0) for r in (4.0, 6.0, 8.0, 10.0, 12.0)
    }
    report = (out / "report.md").read_text()
    assert "### 2D (20,5), 20 steps" in report and "| 3 / 5 |" in report
    assert (out / "plots" / "settings.png").stat().st_size > 10_000


def test_sim_drives_turtlebots_and_draws_their_headings(tmp_path):
    out = tmp_path / "tb3"
    argv = ["sim", "--model", "unicycle", "--offset-m", "0.12", "--robots", "6", "--groups", "2"]
    assert main([*argv, "--trials", "2", "--steps", "60", "--out", str(out), "--quiet"]) == 0
    doc = json.loads((out / "result.json").read_text())
    assert doc["config"]["scenario"]["dynamics"] == "unicycle"
    assert doc["config"]["scenario"]["robot"] == {"offset_m": 0.12}
    assert (out / "snapshots.png").stat().st_size > 10_000


def test_eval_runs_the_turtlebot3_suite_beside_the_point_mass(tmp_path, policy_2d, paper_inits):
    out = tmp_path / "tb3"
    argv = ["eval", "--suite", "tb3", "--out", str(out), "--trials", "2", "--steps-2d", "40"]
    argv += ["--policy-2d", str(policy_2d), "--inits", str(paper_inits), "--only", "(10,2)"]
    assert main([*argv, "--controllers", "gnn", "centralized"]) == 0
    rows = json.loads((out / "results.json").read_text())["results"]
    assert {(r["experiment"], r["dynamics"]) for r in rows} == {
        ("TB3 segregation (10,2)", "unicycle"),
        ("point mass segregation (10,2)", "point_mass"),
    }
    report = (out / "report.md").read_text()
    assert "## Turtlebot3" in report and "| TB3 segregation (10,2) | 2 | 40 |" in report


def test_the_guard_refuses_a_swarm_without_ros2_and_robots_it_has_not(tmp_path, capsys):
    point = tmp_path / "point.toml"
    point.write_text("schema = 1\n[swarm]\nrobots = 4\ngroups = 2\n")
    assert main(["guard", "--config", str(point), "--connect", "tcp/127.0.0.1:1"]) == 2
    assert "the guard is for a ROS 2 swarm" in capsys.readouterr().err
    tb3 = tmp_path / "tb3.toml"
    tb3.write_text(
        "schema = 1\n[swarm]\nrobots = 4\ngroups = 2\n"
        "[robot]\nmodel = 'unicycle'\nbackend = 'ros2'\n"
    )
    assert main(["guard", "--config", str(tb3), "--robots", "9"]) == 2
    assert "robots: [9] are not robots of this swarm (0..3)" in capsys.readouterr().err


def test_the_turtlebot3_suite_refuses_a_3d_horizon(capsys):
    assert main(["eval", "--suite", "tb3", "--steps-3d", "10"]) == 2
    assert "steps-3d: 10 given, but the tb3 suite is 2D only" in capsys.readouterr().err


def test_eval_runs_the_paper_s_training_setting_on_its_own_r6_inits_where_it_published_them(
    tmp_path, policy_2d
):
    from sim import evaluate
    from sim.scenario import is_connected

    rows = {e.name: e for e in evaluate.paper_suite() if e.group == "paper setting"}
    assert len(rows) == 8
    for e in rows.values():
        assert (e.radius_m, e.d_same_m, e.d_diff_m) == (6.0, 3.0, 5.0)
    # 3D (21, 3): the paper's file drawn for R = 6 (connected at 6 m); 2D: seeded draws.
    pos0 = evaluate._inits(rows["paper setting 3D (21,3) d=3/5 R=6"], None, 3)
    assert pos0.shape == (3, 21, 3) and all(is_connected(p, 6.0) for p in pos0)
    out = tmp_path / "ps"
    argv = ["eval", "--out", str(out), "--trials", "2", "--steps-2d", "40"]
    argv += ["--policy-2d", str(policy_2d), "--only", "paper setting 2D (21,3)"]
    assert main([*argv, "--controllers", "gnn"]) == 0
    (row,) = json.loads((out / "results.json").read_text())["results"]
    assert (row["n_robots"], row["radius_m"], row["d_same_m"], row["d_diff_m"]) == (21, 6, 3, 5)
    report = (out / "report.md").read_text()
    assert "training and PyBullet setting" in report and "paper setting 2D (21,3)" in report


def test_eval_refuses_a_filter_that_matches_nothing(capsys):
    assert main(["eval", "--only", "no such experiment"]) == 2
    assert "no experiment name contains" in capsys.readouterr().err


def test_launch_refuses_run_flags_beside_a_swarm_file(capsys):
    from pathlib import Path

    demo = Path(__file__).parents[2] / "deploy" / "swarms" / "demo.toml"
    assert main(["launch", "--config", str(demo), "--robots", "30", "--radio-loss", "0.2"]) == 2
    err = capsys.readouterr().err
    assert "--robots, --radio-loss cannot be combined with a swarm file" in err


def test_launch_refuses_a_priority_the_kernel_has_not(capsys):
    assert main(["launch", "--robots", "4", "--groups", "2", "--rt-priority", "100"]) == 2
    err = capsys.readouterr().err.strip()
    assert (
        err == "zenswarm launch: error: clock: rt_priority 100 must be an integer in 0..98 (0: off)"
    )


@pytest.mark.parametrize(
    ("mocap", "message"),
    [
        (
            "source = 'motioncapture'\nsystem = 'mock'",
            "mocap: source 'motioncapture' reads a lab's mocap system",
        ),
        ("source = 'replay'\nfile = 'poses.csv'", "mocap: source 'replay' reads a lab's"),
        ("source = 'qtm'\nhost = '10.11.12.13'", "mocap: host '10.11.12.13': a simulated run"),
    ],
)
def test_launch_refuses_a_mocap_system_its_robots_are_not_in(tmp_path, capsys, mocap, message):
    config = tmp_path / "lab.toml"
    config.write_text(
        "schema = 1\n[swarm]\nrobots = 4\ngroups = 2\n[robot]\nmodel = 'unicycle'\n"
        f"backend = 'ros2'\n[mocap]\n{mocap}\n"
    )
    out = tmp_path / "run"
    assert main(["launch", "--config", str(config), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"zenswarm launch: error: {message}") and "\n" not in err
    assert not out.exists()  # nothing started, nothing written


def test_launch_refuses_hubs_in_direct_mode(capsys):
    argv = ["launch", "--robots", "4", "--groups", "2", "--radio", "direct", "--network", "hubs"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("zenswarm launch: error: network: mode 'hubs' needs the radio process")


@pytest.mark.parametrize(("radio", "network"), [("radio", "hubs"), ("direct", "router")])
def test_the_network_follows_the_radio_unless_named(radio, network):
    from sim.scenario import Scenario
    from sim.spec import RunSpec

    assert RunSpec(Scenario(4, 2), 10, "p.pt", radio=radio).network == network
    assert RunSpec(Scenario(4, 2), 10, "p.pt", network="router").network == "router"


def test_the_demo_runs_its_swarm_file_and_takes_the_launch_flags():
    """`zenswarm demo` is deploy/swarms/demo.toml's run; launch's flags change it."""
    from pathlib import Path

    from deploy.cli import build_parser, launch_spec
    from deploy.swarmfile import load_spec

    demo = Path(__file__).parents[2] / "deploy" / "swarms" / "demo.toml"
    args = build_parser().parse_args(["demo"])
    assert launch_spec(args) == load_spec(demo) and args.out == Path("runs/demo")
    args = build_parser().parse_args(["demo", "--robots", "8", "--ticks", "5", "--seed", "2"])
    spec = launch_spec(args)
    assert (spec.scenario.n_robots, spec.scenario.n_groups, spec.ticks, spec.seed) == (8, 4, 5, 2)


def test_train_runs_a_curriculum_each_stage_from_the_one_before(tmp_path, monkeypatch, capsys):
    from dataclasses import replace

    from agent import policy
    from sim import train as trainer
    from tests.sim.test_train import tiny_config

    tiny = replace(tiny_config(), episodes=2)
    monkeypatch.setitem(trainer.RECIPES, "tiny-a", tiny)
    monkeypatch.setitem(trainer.RECIPES, "tiny-b", replace(tiny, start_beta=0.7))
    monkeypatch.setitem(trainer.CURRICULA, 2, ("tiny-a", "tiny-b"))
    out = tmp_path / "train"
    assert main(["train", "--out", str(out), "--quiet"]) == 0
    first = out / "stage1-tiny-a" / "policy.pt"
    assert first.is_file() and "stage 1 of 2: tiny-a" in capsys.readouterr().err
    training = policy.load(out / "policy.pt", dim=2).manifest.training
    assert training["init_from"] == str(first) and training["start_beta"] == 0.7
