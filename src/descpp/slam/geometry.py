"""Pose helpers: SE(3) from/to 6-vectors, projection of stereo observations."""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def se3_from_vec(x: np.ndarray) -> np.ndarray:
    """(6,) rotation vector + translation -> 4x4."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(x[:3]).as_matrix()
    T[:3, 3] = x[3:]
    return T


def vec_from_se3(T: np.ndarray) -> np.ndarray:
    return np.r_[Rotation.from_matrix(T[:3, :3]).as_rotvec(), T[:3, 3]]


def project_stereo(T_cw: np.ndarray, X: np.ndarray, K: np.ndarray, baseline: float):
    """World points (N, 3) -> (N, 3) [u, v, u_right] and camera depths (N,)."""
    Xc = X @ T_cw[:3, :3].T + T_cw[:3, 3]
    z = Xc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[0, 0] * Xc[:, 0] / z + K[0, 2]
        v = K[1, 1] * Xc[:, 1] / z + K[1, 2]
        ur = u - K[0, 0] * baseline / z
    return np.stack([u, v, ur], 1), z
