"""grasp.overlay.draw_grasps: one drawing of grasps (RGB in, RGB colours) for the service and the contact sheet."""
import numpy as np
import pytest

from grasp.overlay import BEST_COLOUR, JAW_COLOUR, OPENING_COLOUR, draw_grasps
from grasp.rectangle import Grasp

# Opening along x (angle 0): corners 0 -> 1 and 2 -> 3 are the opening's sides (horizontal, y = 90
# and 110), edges 1 -> 2 and 3 -> 0 the jaws (vertical, x = 60 and 140).
GRASP = Grasp(100, 100, 0.0, 80, 20, quality=0.9)


def test_jaws_are_red_and_the_opening_green_in_rgb_order():
    drawn = draw_grasps(np.zeros((200, 200, 3), np.uint8), [GRASP], ranked=False)
    assert tuple(drawn[100, 140]) == JAW_COLOUR and tuple(drawn[100, 60]) == JAW_COLOUR
    # The opening's sides are one (anti-aliased) pixel thick: green dominates, in the middle channel.
    for side in (drawn[90, 100], drawn[110, 100]):
        assert side.argmax() == int(np.argmax(OPENING_COLOUR)) == 1 and side[1] > 150
    assert not drawn[100, 100].any(), "ranked=False marks no centre"


def test_ranked_marks_the_best_centre_and_leaves_the_input_alone():
    image = np.zeros((200, 200, 3), np.uint8)
    drawn = draw_grasps(image, [GRASP, Grasp(40, 40, 0.5, 30, 10, quality=0.3)])
    assert tuple(drawn[100, 100]) == BEST_COLOUR
    assert not image.any()


def test_a_grey_image_is_refused():
    with pytest.raises(ValueError, match="H x W x 3"):
        draw_grasps(np.zeros((20, 20), np.uint8), [GRASP])
