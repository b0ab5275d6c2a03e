"""Small geometric helpers shared by the filter, the simulator and the metrics."""
from __future__ import annotations

import numpy as np


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles to (-pi, pi].

    a : array of any shape (rad). Returns an array of the same shape (rad).
    """
    w = np.pi - np.mod(np.pi - np.asarray(a, dtype=float), 2.0 * np.pi)
    return float(w) if np.ndim(w) == 0 else w


def yaw_to_quaternion(yaw: np.ndarray) -> np.ndarray:
    """Quaternion (qx, qy, qz, qw) of a rotation by ``yaw`` about z.

    yaw : (T,) rad. Returns (T, 4).
    """
    yaw = np.asarray(yaw, dtype=float)
    q = np.zeros(yaw.shape + (4,))
    q[..., 2] = np.sin(yaw / 2.0)
    q[..., 3] = np.cos(yaw / 2.0)
    return q
