"""The run's pictures: the animation of a trial."""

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
