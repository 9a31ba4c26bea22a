"""Drawing grasps on an image (OpenCV only): the service's overlay, the client's --save, the
synthetic contact sheet.

The image is uint8 ``H x W x 3`` in **RGB** order (what ``grasp.imageio.read_rgb`` returns) and the
colours below are RGB triples: a BGR image from ``cv2.imread`` must be converted first, or the jaws
come out blue.
"""
from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from grasp.rectangle import Grasp

JAW_COLOUR = (220, 40, 40)       # red: the two jaws (the edges across the opening)
OPENING_COLOUR = (40, 200, 60)   # green: the opening's sides
BEST_COLOUR = (255, 215, 0)      # yellow: the centre of the best grasp
LABEL_COLOUR = (255, 255, 255)


def draw_grasps(rgb: np.ndarray, grasps: Sequence[Grasp], ranked: bool = True) -> np.ndarray:
    """A copy of ``rgb`` with each grasp's rectangle drawn, the first on top.

    ``ranked``: also mark each centre and write ``rank:quality`` beside it (predictions, best
    first); ``False`` draws the rectangles alone (ground-truth labels have no rank).
    """
    image = np.ascontiguousarray(rgb, dtype=np.uint8).copy()
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"draw_grasps needs an H x W x 3 image, got shape {image.shape}")
    thickness = max(1, round(max(image.shape[:2]) / 400))
    for rank, grasp in reversed(list(enumerate(grasps))):
        corners = np.round(grasp.corners()).astype(np.int32)
        points = [tuple(int(v) for v in c) for c in corners]
        # Corner 0 -> 1 is the opening axis, so edges 1-2 and 3-0 are the jaws.
        cv2.line(image, points[0], points[1], OPENING_COLOUR, thickness, cv2.LINE_AA)
        cv2.line(image, points[2], points[3], OPENING_COLOUR, thickness, cv2.LINE_AA)
        cv2.line(image, points[1], points[2], JAW_COLOUR, thickness + 1, cv2.LINE_AA)
        cv2.line(image, points[3], points[0], JAW_COLOUR, thickness + 1, cv2.LINE_AA)
        if not ranked:
            continue
        centre = (int(round(grasp.x)), int(round(grasp.y)))
        cv2.circle(image, centre, thickness + 1, BEST_COLOUR if rank == 0 else JAW_COLOUR, -1, cv2.LINE_AA)
        cv2.putText(image, f"{rank + 1}:{grasp.quality:.2f}", (centre[0] + 4, centre[1] - 4),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.35 * thickness, LABEL_COLOUR, 1, cv2.LINE_AA)
    return image
