"""The per-message Zenoh benchmark runs over the launcher's network and writes every case."""

import json
import sys

from benchmarks import zenoh_cost


def test_every_way_of_taking_a_message_is_measured(tmp_path, monkeypatch):
    out, network = tmp_path / "cost.json", "hubs"
    argv = ["zenoh_cost", "--messages", "12", "--rounds", "1", "--sizes", "72"]
    monkeypatch.setattr(sys, "argv", [*argv, "--networks", network, "--out", str(out)])
    zenoh_cost.main()
    rows = json.loads(out.read_text())["rows"]
    cases = {(r["network"], r["mode"], r["gap_ms"]) for r in rows}
    gaps = {g * 1e3 for g in zenoh_cost.GAPS_S}
    assert cases == {(network, m, g) for m in zenoh_cost.MODES for g in gaps}
    assert all(r["bytes"] == 72 and r["process_us"] > 0 for r in rows)
