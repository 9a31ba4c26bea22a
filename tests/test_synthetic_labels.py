"""Where the synthetic labels sit: antipodal chords on a part, away from an elongated part's ends."""
from __future__ import annotations

import numpy as np
import pytest

from training.synthetic import generate_dataset
from training.synthetic.grasps import GripperSpec, antipodal_grasps

RES = 0.001  # metres per grid cell


def _bar_grasps(end_margin: float, seed: int = 0):
    """Labels on a 120 x 16 mm bar lying along the grid's columns, 10 mm high."""
    part = np.zeros((60, 160), bool)
    part[22:38, 20:140] = True
    heights = np.where(part, 0.01, 0.0)
    spec = GripperSpec(end_margin=end_margin)
    found = antipodal_grasps(np.random.default_rng(seed), part, heights, RES, spec, jaw_half_m=0.004,
                             max_chord_m=0.05, n_max=30, n_samples=400)
    columns = np.array([0.5 * (g.p1[1] + g.p2[1]) for g in found])
    return found, columns


def test_labels_span_the_bar_without_a_margin():
    found, columns = _bar_grasps(0.0)
    assert len(found) >= 6
    assert columns.min() < 20 + 0.15 * 120 and columns.max() > 140 - 0.15 * 120


def test_end_margin_keeps_labels_off_the_ends():
    found, columns = _bar_grasps(0.2)
    assert len(found) >= 6
    assert columns.min() >= 20 + 0.2 * 120 - 1 and columns.max() <= 140 - 0.2 * 120 + 1


def test_a_round_part_has_no_ends():
    yy, xx = np.mgrid[:60, :60]
    part = (yy - 30) ** 2 + (xx - 30) ** 2 < 20 ** 2
    heights = np.where(part, 0.02, 0.0)
    counts = [len(antipodal_grasps(np.random.default_rng(1), part, heights, RES, GripperSpec(end_margin=m),
                                   jaw_half_m=0.004, max_chord_m=0.06, n_max=20)) for m in (0.0, 0.3)]
    assert counts[0] == counts[1] > 0


def test_end_margin_changes_labels_only(tmp_path):
    for margin in (0.0, 0.2):
        generate_dataset(tmp_path / str(margin), 2, seed=5, end_margin=margin)
    for name in ("pcd0100r.png", "pcd0100d.tiff", "pcd0101r.png"):
        assert (tmp_path / "0.0/01" / name).read_bytes() == (tmp_path / "0.2/01" / name).read_bytes()


@pytest.mark.parametrize("margin", [-0.1, 0.5])
def test_generate_dataset_rejects_a_margin_outside_its_range(tmp_path, margin):
    with pytest.raises(ValueError, match="end-margin"):
        generate_dataset(tmp_path / "out", 1, end_margin=margin)
