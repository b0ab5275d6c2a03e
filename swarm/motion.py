"""Vehicle motion models for the filter (pluggable; vectorised over particles).

A motion model maps poses ``(N, 3)`` = (x [m], y [m], phi [rad]) and one control
``u (2,)`` over ``dt`` [s] to new poses, and gives the Jacobians used to
propagate the pose covariance in FastSLAM 2.0's predict step.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from swarm.geometry import wrap_angle


class MotionModel(Protocol):
    """Interface every motion model implements (see ``BicycleModel``)."""

    def move(self, pose: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
        """New poses (N, 3) from poses (N, 3), control u (2,), dt [s]."""
        ...

    def jacobians(self, pose: np.ndarray, u: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """(Gv (N, 3, 3), Gu (N, 3, 2)): d move / d pose and d move / d control."""
        ...


@dataclass(frozen=True)
class BicycleModel:
    """Bailey's vehicle (paper eq. 1): control u = (V [m/s], G [rad] steer angle).

    x += V dt cos(G + phi); y += V dt sin(G + phi); phi += V dt sin(G) / WB.
    """

    wheelbase: float = 4.0  # WB [m]

    def move(self, pose: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
        """Poses (N, 3) after control u = (V, G) for dt seconds (eq. 1)."""
        v, g = float(u[0]), float(u[1])
        heading = g + pose[:, 2]
        out = np.empty_like(pose)
        out[:, 0] = pose[:, 0] + v * dt * np.cos(heading)
        out[:, 1] = pose[:, 1] + v * dt * np.sin(heading)
        out[:, 2] = wrap_angle(pose[:, 2] + v * dt * np.sin(g) / self.wheelbase)
        return out

    def jacobians(self, pose: np.ndarray, u: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Gv (N, 3, 3) and Gu (N, 3, 2) of eq. 1 at ``pose`` (Bailey's predict.m)."""
        v, g = float(u[0]), float(u[1])
        n = pose.shape[0]
        s, c = np.sin(g + pose[:, 2]), np.cos(g + pose[:, 2])
        gv = np.zeros((n, 3, 3))
        gv[:, 0, 0] = gv[:, 1, 1] = gv[:, 2, 2] = 1.0
        gv[:, 0, 2] = -v * dt * s
        gv[:, 1, 2] = v * dt * c
        gu = np.empty((n, 3, 2))
        gu[:, 0, 0] = dt * c
        gu[:, 0, 1] = -v * dt * s
        gu[:, 1, 0] = dt * s
        gu[:, 1, 1] = v * dt * c
        gu[:, 2, 0] = dt * np.sin(g) / self.wheelbase
        gu[:, 2, 1] = v * dt * np.cos(g) / self.wheelbase
        return gv, gu


@dataclass(frozen=True)
class UnicycleModel:
    """Differential-drive / unicycle vehicle: control u = (v [m/s], omega [rad/s]).

    Discretisation: forward Euler with the heading at the *start* of the step,

        x += v dt cos(phi); y += v dt sin(phi); phi = wrap(phi + omega dt).

    (Not the exact circular arc: at the MRCLAM odometry rate, dt ~ 0.015 s with |omega| <= 0.6
    rad/s, the Euler chord error is < 1e-5 m per step, and the replay splits long odometry gaps
    into short sub-steps.)
    """

    def move(self, pose: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
        """Poses (N, 3) after control u = (v, omega) held for dt seconds."""
        v, w = float(u[0]), float(u[1])
        phi = pose[:, 2]
        out = np.empty_like(pose)
        out[:, 0] = pose[:, 0] + v * dt * np.cos(phi)
        out[:, 1] = pose[:, 1] + v * dt * np.sin(phi)
        out[:, 2] = wrap_angle(phi + w * dt)
        return out

    def jacobians(self, pose: np.ndarray, u: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Gv (N, 3, 3) = d move / d pose and Gu (N, 3, 2) = d move / d (v, omega)."""
        v = float(u[0])
        n = pose.shape[0]
        s, c = np.sin(pose[:, 2]), np.cos(pose[:, 2])
        gv = np.zeros((n, 3, 3))
        gv[:, 0, 0] = gv[:, 1, 1] = gv[:, 2, 2] = 1.0
        gv[:, 0, 2] = -v * dt * s
        gv[:, 1, 2] = v * dt * c
        gu = np.zeros((n, 3, 2))
        gu[:, 0, 0] = dt * c
        gu[:, 1, 0] = dt * s
        gu[:, 2, 1] = dt
        return gv, gu
