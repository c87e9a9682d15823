"""The robustness benchmark's bookkeeping (its trials are real runs: `python -m
benchmarks.robustness`, not run here)."""

import json

import pytest

from benchmarks import robustness


def test_a_partial_run_keeps_the_rows_and_the_note_it_did_not_rerun(tmp_path):
    path = tmp_path / "robustness.json"
    old = {"benchmark": "robustness", "when": "then", "host": {"loop_s": 1.0}}
    old |= {"note": "seeds 3-9 added later", "scenarios": {"no fault": {"success_rate": 1.0}}}
    path.write_text(json.dumps(old))
    assert robustness.previous_doc(path) == {
        "note": "seeds 3-9 added later",
        "scenarios": {"no fault": {"success_rate": 1.0}},
    }
    path.write_text("{not json")
    assert robustness.previous_doc(path) == {}
    path.write_text(json.dumps({"scenarios": ["no fault"]}))
    assert robustness.previous_doc(path) == {}
    assert robustness.previous_doc(tmp_path / "none.json") == {}


def test_an_unknown_scenario_is_refused_by_name(monkeypatch, capsys):
    monkeypatch.setattr("sys.argv", ["robustness", "--only", "freeze everyone"])
    with pytest.raises(SystemExit) as stop:
        robustness.main()
    assert stop.value.code == 2
    assert "no scenario 'freeze everyone'" in capsys.readouterr().err
