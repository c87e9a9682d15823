"""Every benchmark's results file says how fast the host was when it ran."""

import json

from benchmarks.timing import write_result


def test_a_results_file_carries_the_hosts_speed_beside_its_figures(tmp_path):
    out = tmp_path / "results" / "x.json"
    doc = write_result(out, "x", {"figure": 1.5}, probe_steps=100_000)
    saved = json.loads(out.read_text())
    assert saved == doc
    assert saved["benchmark"] == "x" and saved["figure"] == 1.5
    host = saved["host"]
    assert host["python_loop_steps"] == 100_000
    assert 0 < host["python_loop_s"] < 10
    assert 0 < host["pipe_round_trip_us"] < 100_000
    assert len(host["load_average"]) == 3
    assert "cpuidle_driver" in host  # None where the kernel has no cpuidle


def test_the_probe_can_be_left_out(tmp_path):
    doc = write_result(tmp_path / "y.json", "y", {"figure": 2}, probe_steps=0)
    assert "host" not in doc and doc["figure"] == 2
