"""Rotations for the tests that check poses: a vector turned by a quaternion."""
import numpy as np


def rotate(quaternion, vector) -> np.ndarray:
    """``vector`` turned by the unit quaternion ``(x, y, z, w)``, through its rotation matrix."""
    x, y, z, w = quaternion
    m = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    return m @ np.asarray(vector, dtype=float)
