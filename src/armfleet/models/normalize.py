"""Invertible trajectory normalisation, per robot, from its home posture and joint limits.

    tau_norm = (q - q_home) / (SCALE (upper - lower))        (14, 7) -> flattened (98,),  SCALE = 0.05

Per robot because every robot starts at its own home and has its own limits; from limits and home (not from data
statistics) so it needs no dataset, is exactly invertible, and means the same on a new robot with five
demonstrations as on a training robot. Subtracting home makes every trajectory start near zero; dividing by
5% of the range puts all joints on a comparable scale whatever their travel, and gives the reaching
motions of the workspace about unit root-mean-square (0.5 of the range gave 0.1, too small for the VAE and the
meta-learners to see past their initial noise).
"""

from __future__ import annotations

import numpy as np

SCALE = 0.05


def scales(robot) -> tuple[np.ndarray, np.ndarray]:
    return robot.home, SCALE * (robot.upper - robot.lower)


def normalize(robot, q) -> np.ndarray:
    """Joint trajectories (..., 14, 7) in radians -> normalised vectors (..., 98)."""
    home, half = scales(robot)
    q = np.asarray(q)
    return ((q - home) / half).reshape(q.shape[:-2] + (-1,))


def denormalize(robot, tau) -> np.ndarray:
    """Inverse of :func:`normalize`: (..., 98) -> (..., 14, 7) radians."""
    home, half = scales(robot)
    tau = np.asarray(tau)
    return tau.reshape(tau.shape[:-1] + (14, 7)) * half + home
