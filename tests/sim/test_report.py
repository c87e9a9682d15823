"""The run's pictures: the animation of a trial."""

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
import pytest
from PIL import Image

from sim.report import animate


def _pixels_of(image: Image.Image, rgb, tol: int = 12) -> int:
    """How many pixels of image are within tol of the colour rgb (0-255 per channel)."""
    px = np.asarray(image.convert("RGB")).astype(int)
    return int((np.abs(px - np.asarray(rgb)).max(axis=2) <= tol).sum())


@pytest.mark.parametrize("dim", [2, 3])
def test_the_animation_has_a_frame_per_step_and_keeps_every_groups_colour(tmp_path, dim):
    rng = np.random.default_rng(0)
    frames = rng.normal(size=(12, 9, dim)).cumsum(axis=0) * 0.3
    groups = np.arange(9) % 3
    path = animate(frames, groups, np.arange(0, 120, 10), "three groups", tmp_path / "swarm.gif")
    gif = Image.open(path)
    assert gif.n_frames == 12 and gif.size == (500, 500) and gif.info["loop"] == 0
    tab10 = (np.asarray(plt.get_cmap("tab10").colors[:3]) * 255).round()
    seen = []
    for i in (0, 11):
        gif.seek(i)
        frame = gif.convert("RGB")
        assert all(_pixels_of(frame, c) > 3 * 20 for c in tab10)  # 3 robots of each colour
        seen.append(np.asarray(frame))
    assert (seen[0] != seen[1]).any()  # the robots moved


def test_a_run_s_faults_are_marked_where_they_acted():
    """Each fault's window shaded on both panels (to the run's end without until_tick), an
    event a line at its tick, one legend entry a kind."""
    from sim.report import mark_faults

    fig, axes = plt.subplots(1, 2)
    faults = [
        {"kind": "radio_loss", "at_tick": 0, "until_tick": 100, "robots": [], "rate": 0.2},
        {"kind": "kill", "at_tick": 50, "until_tick": None, "robots": [3]},
        {"kind": "mocap_dropout", "at_tick": 300, "until_tick": None, "robots": [2]},
        {"kind": "radio_loss", "at_tick": 200, "until_tick": 250, "robots": [], "rate": 0.5},
        {"kind": "restart", "at_tick": 120, "until_tick": None, "robots": [4]},  # 1 tick down
    ]
    handles = mark_faults(axes, faults, horizon=400)
    kinds = ["radio loss", "kill", "mocap dropout", "restart"]
    assert [h.get_label() for h in handles] == kinds
    for ax in axes:
        spans = sorted((p.get_x(), p.get_x() + p.get_width()) for p in ax.patches)
        assert spans == [(0, 100), (120, 121), (200, 250), (300, 400)]
        assert [line.get_xdata()[0] for line in ax.lines] == [50]
    plt.close(fig)


def test_the_metrics_plot_of_a_run_with_faults_shows_them(tmp_path):
    from sim.controllers import local
    from sim.report import FAULT_COLORS, plot_metrics
    from sim.rollout import rollout
    from sim.scenario import Scenario, draw_initial_positions

    sc = Scenario(8, 2)
    pos0 = draw_initial_positions(sc, 1, 0)
    run = rollout(sc, lambda p, v: local(p, v, sc), pos0, 60, every=10)
    plain = plot_metrics(run, "no faults", tmp_path / "plain.png")
    faults = [{"kind": "freeze", "at_tick": 10, "until_tick": 40, "robots": [1]}]
    marked = plot_metrics(run, "a freeze", tmp_path / "marked.png", faults=faults)
    purple = (np.asarray(matplotlib.colors.to_rgb(FAULT_COLORS["freeze"])) * 255).round()
    # The shade is the kind's colour at 18% over white: its hue, far lighter.
    shade = (255 - 0.18 * (255 - purple)).round()
    assert _pixels_of(Image.open(marked), shade, tol=6) > 2000
    assert _pixels_of(Image.open(plain), shade, tol=6) == 0
