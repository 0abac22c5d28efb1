"""src.analysis: measurements that explain results."""

import cv2
import numpy as np

from src.analysis.mask_resolution import mask_change, sweep, table


def test_mask_change_counts_differing_pixels():
    a = np.zeros((3, 4, 4), np.uint8)
    b = a.copy()
    b[0, 0, :2] = 1
    b[2, 3, 3] = 1
    assert mask_change(a, a) == 0
    assert mask_change(a, b) == mask_change(b, a) == 3


def test_ground_truth_masks_show_an_in_plane_bend_more_than_a_bend_in_depth(tmp_path):
    result = sweep(step_v=2.5, frames=16, models=None, figure=tmp_path / "masks.png")
    lines = result["lines"]
    assert set(lines) == {"common", "left", "center"}
    for row in lines.values():
        assert len(row["volts"]) == 3 and len(row["oracle"]) == 2 and "learned" not in row
    # the left muscle bends the module sideways in the image; the center muscle bends it away from the camera
    assert lines["left"]["oracle"][0] > 3 * lines["center"]["oracle"][0] > 0
    assert "| left | oracle |" in table(result)
    figure = cv2.imread(str(tmp_path / "masks.png"))
    side = 2 * 96  # the patch size, drawn at twice its pixels
    assert figure.shape == (3 * 2 * side, 2 * side, 3)  # two voltages per line; patch | ground truth
