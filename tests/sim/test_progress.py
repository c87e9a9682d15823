"""The progress file between the sim server and the launcher's bar."""

import numpy as np

from sim.progress import ProgressWriter, read_progress


def test_progress_is_written_at_most_twice_a_second_and_always_at_the_last_tick(tmp_path):
    path = tmp_path / "progress.json"
    writer = ProgressWriter(path, every_s=60.0)
    pos = np.array([[0.0, 1.0], [2.0, 3.0]])
    writer.maybe(0, 10, pos, lambda: 2, commanding=2, missed=0)
    writer.maybe(
        5, 10, pos + 1, lambda: 2, commanding=1, missed=1
    )  # within the minute: not written
    assert read_progress(path)["tick"] == 0
    writer.maybe(9, 10, pos + 2, lambda: 1, commanding=1, missed=1)  # the last tick: written
    doc = read_progress(path)
    assert (doc["tick"], doc["ticks"], doc["alive"], doc["commanding"]) == (9, 10, 1, 1)
    assert doc["missed"] == 1
    np.testing.assert_allclose(doc["pos"], pos + 2)
    assert [p.name for p in tmp_path.iterdir()] == ["progress.json"]  # no partial file left


def test_no_progress_or_an_unreadable_one_reads_as_none(tmp_path):
    assert read_progress(tmp_path / "progress.json") is None
    (tmp_path / "progress.json").write_text('{"tick": 3')
    assert read_progress(tmp_path / "progress.json") is None
    ProgressWriter(None).maybe(0, 1, np.zeros((1, 2)), lambda: 1, 1, 0)  # no path: nothing written
    assert not list(tmp_path.glob("*.part"))


def test_the_launchers_bar_shows_the_metrics_and_survives_positions_it_cannot_judge(tmp_path):
    from deploy.launch import LiveView
    from sim.scenario import Scenario
    from sim.spec import RunSpec

    path = tmp_path / "progress.json"
    view = LiveView(RunSpec(Scenario(4, 2), 10, "p.pt"), path)
    view.poll()  # no progress yet: no bar
    assert view.bar is None
    apart = np.array([[0.0, 0.0], [0.5, 0.0], [20.0, 0.0], [20.5, 0.0]])  # two pairs, far apart
    ProgressWriter(path).maybe(4, 10, apart, lambda: 4, 3, 2)
    view.poll()
    shown = view.bar.postfix
    assert view.bar.n == 5 and "alive=4/4" in shown and "commanding=3/4" in shown
    assert "missed=2" in shown and "components=" in shown and "success=" in shown
    ProgressWriter(path).maybe(9, 10, np.zeros((3, 2)), lambda: 4, 4, 2)  # 3 robots of 4
    view.close()  # the metrics fail on it: the bar still moves, without them
    assert view.bar.n == 10 and "components=" not in view.bar.postfix
