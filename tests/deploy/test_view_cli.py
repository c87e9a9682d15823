"""The watching commands' bad input: one line naming the field, nothing started."""

import subprocess
import sys

import pytest

from deploy.cli import main


def test_replay_of_a_missing_or_foreign_file_says_so(tmp_path, capsys):
    assert main(["replay", str(tmp_path / "none.mcap")]) == 2
    assert "recording: " in capsys.readouterr().err
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    assert main(["replay", str(bad)]) == 2
    assert "recording: not an MCAP file" in capsys.readouterr().err


def test_replay_refuses_a_bad_port_and_speed(tmp_path, capsys):
    from agent import policy as policy_mod
    from deploy.foxglove_view import FoxgloveSink
    from sim.scenario import Scenario
    from sim.spec import RunSpec

    spec = RunSpec(Scenario(4, 2), 10, str(policy_mod.shipped_path(2)))
    path = tmp_path / "run.mcap"
    FoxgloveSink(spec, mcap_path=path, record="scene").close()
    assert main(["replay", str(path), "--view", "70000"]) == 2
    assert "view: 70000 is not a TCP port" in capsys.readouterr().err
    assert main(["replay", str(path), "--view", "0", "--speed", "0"]) == 2
    assert "speed: 0.0 must be > 0" in capsys.readouterr().err
    assert main(["replay", str(path)]) == 0
    assert "0 messages" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["launch", "--record", "most"], "invalid choice: 'most'"),
        (["launch", "--view", "-3"], "view: -3 is not a TCP port"),
    ],
)
def test_launch_refuses_a_bad_recording_or_view_flag(argv, needle):
    out = subprocess.run(
        [sys.executable, "-m", "deploy.cli", *argv, "--robots", "4", "--groups", "2"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2 and needle in out.stderr, out.stderr


def test_top_refuses_an_unknown_sort_column(tmp_path, capsys):
    (tmp_path / "s.toml").write_text("schema = 1\n[swarm]\nrobots = 4\ngroups = 2\n")
    argv = ["top", "--config", str(tmp_path / "s.toml"), "--connect", "tcp/127.0.0.1:9"]
    assert main([*argv, "--sort", "speed"]) == 2
    assert "sort: 'speed' (choose from id, group" in capsys.readouterr().err


def test_launch_refuses_a_view_port_that_is_taken(tmp_path):
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        out = subprocess.run(
            [sys.executable, "-m", "deploy.cli", "launch", "--robots", "4", "--groups", "2"]
            + ["--view", str(port), "--out", str(tmp_path / "run")],
            capture_output=True,
            text=True,
            timeout=120,
        )
    assert out.returncode == 2
    assert f"view: cannot listen on 127.0.0.1:{port}" in out.stderr, out.stderr
    assert not (tmp_path / "run").exists()  # nothing started, nothing written


def test_a_viewer_that_reads_nothing_does_not_hold_the_view_s_close(capsys):
    """foxglove-sdk's server waits at its stop for every viewer's closing handshake; a viewer
    that subscribed and then stopped reading gets dropped instead."""
    import time

    from agent import policy as policy_mod
    from agent.transport import free_tcp_port
    from deploy.foxglove_view import SERVER_STOP_S, FoxgloveSink
    from sim.scenario import Scenario
    from sim.spec import RunSpec
    from tests.deploy.foxglove_client import FoxgloveClient

    spec = RunSpec(Scenario(20, 4), 100, str(policy_mod.shipped_path(2)), seed=1)
    sink = FoxgloveSink(spec, port=free_tcp_port(), record="none")
    client = FoxgloveClient(f"ws://127.0.0.1:{sink.port}", timeout_s=10.0)
    try:
        client.wait_for_topics(["/metrics"], timeout_s=10.0)
        client.subscribe(["/metrics"])
        got: dict = {}
        for k in range(100):  # until the server sends: the subscription has reached it
            sink.json["metrics"].log({"tick": -1}, log_time=k)
            got = client.collect(lambda g: "/metrics" in g, timeout_s=0.1)
            if got:
                break
        assert got, "the view never sent the subscribed channel"
        blob = "x" * 60_000
        for k in range(800):  # 48 MB: more than the client's queue and loopback buffers hold
            sink.json["metrics"].log({"tick": k, "pad": blob}, log_time=k)
        started = time.monotonic()
        sink.close()
        assert time.monotonic() - started < SERVER_STOP_S + 1.0
    finally:
        client.ws.close_timeout = 0.5  # its server is gone: no closing handshake to wait for
        client.close()
    assert "did not close its connection" in capsys.readouterr().out
