"""Pose optimisation and local bundle adjustment on stereo observations, as ORB-SLAM2's
``Optimizer::PoseOptimization`` and ``LocalBundleAdjustment`` (Huber kernel, chi-square outlier
tests at 95 %), with scipy's least squares in place of g2o.

Observations are rows ``[u, v, u_right]`` in pixels, ``u_right`` nan for a monocular one; each
residual is divided by the keypoint's scale (ORB-SLAM's inverse sigma).
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix

from .geometry import project_stereo, se3_from_vec, vec_from_se3

CHI2_MONO, CHI2_STEREO = 5.991, 7.815  # 95 % of chi-square with 2 / 3 degrees of freedom


def _finite(r: np.ndarray) -> np.ndarray:
    return np.nan_to_num(r, nan=1e3, posinf=1e3, neginf=-1e3)


def optimize_pose(T_cw: np.ndarray, X: np.ndarray, obs: np.ndarray, inv_sigma: np.ndarray, K: np.ndarray,
                  baseline: float, rounds: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Motion-only optimisation of ``T_cw`` (4, 4) against world points ``X`` (M, 3) seen at ``obs``
    (M, 3) with ``inv_sigma`` (M,); ``rounds`` of optimise-then-reject. Returns the pose and the
    inlier mask (M,) bool."""
    stereo = np.isfinite(obs[:, 2])
    inlier = np.ones(len(X), bool)
    x = vec_from_se3(T_cw)
    for _ in range(rounds):
        if inlier.sum() < 3:
            break

        def residual(v, sel=inlier):
            p, _ = project_stereo(se3_from_vec(v), X[sel], K, baseline)
            r = (p - np.nan_to_num(obs[sel])) * inv_sigma[sel, None]
            r[~stereo[sel], 2] = 0.0
            return _finite(r.ravel())

        x = least_squares(residual, x, loss="huber", f_scale=np.sqrt(CHI2_STEREO), max_nfev=20).x
        p, z = project_stereo(se3_from_vec(x), X, K, baseline)
        e = ((p - np.nan_to_num(obs)) * inv_sigma[:, None]) ** 2
        chi2 = np.where(stereo, e.sum(1), e[:, :2].sum(1))
        inlier = (chi2 < np.where(stereo, CHI2_STEREO, CHI2_MONO)) & (z > 0)
    return se3_from_vec(x), inlier


def bundle_adjust(poses: list[np.ndarray], X: np.ndarray, pose_index: np.ndarray, point_index: np.ndarray,
                  obs: np.ndarray, inv_sigma: np.ndarray, K: np.ndarray, baseline: float):
    """Jointly refine the poses ``T_cw`` (the first one held fixed, fixing the gauge) and the points
    ``X`` (P, 3) from observations: row i sees point ``point_index[i]`` from pose ``pose_index[i]`` at
    ``obs[i]`` (3,). Sparse trust-region least squares with a Huber kernel.

    Returns (refined poses, refined points (P, 3), chi2 (M,) of each observation afterwards).
    """
    stereo = np.isfinite(obs[:, 2])
    n_pose = len(poses) - 1
    x0 = np.r_[np.concatenate([vec_from_se3(T) for T in poses[1:]]) if n_pose else [], X.ravel()]

    def unpack(x):
        return [poses[0]] + [se3_from_vec(x[6 * i:6 * i + 6]) for i in range(n_pose)], x[6 * n_pose:].reshape(-1, 3)

    def residual(x):
        Ts, pts = unpack(x)
        r = np.zeros((len(obs), 3))
        for k, T in enumerate(Ts):
            sel = pose_index == k
            if sel.any():
                p, _ = project_stereo(T, pts[point_index[sel]], K, baseline)
                r[sel] = p - np.nan_to_num(obs[sel])
        r[~stereo, 2] = 0.0
        return _finite((r * inv_sigma[:, None]).ravel())

    # Each residual row depends on its point's 3 coordinates and (unless fixed) its pose's 6.
    sparsity = lil_matrix((3 * len(obs), len(x0)), dtype=np.uint8)
    rows = np.arange(len(obs))
    for c in range(3):
        for j in range(3):
            sparsity[3 * rows + c, 6 * n_pose + 3 * point_index + j] = 1
        for k in range(1, n_pose + 1):
            sel = rows[pose_index == k]
            for j in range(6):
                sparsity[3 * sel + c, 6 * (k - 1) + j] = 1
    sol = least_squares(residual, x0, jac_sparsity=sparsity, loss="huber", f_scale=np.sqrt(CHI2_STEREO),
                        max_nfev=15, x_scale="jac", method="trf")
    Ts, pts = unpack(sol.x)
    err = sol.fun.reshape(-1, 3) ** 2
    return Ts, pts, np.where(stereo, err.sum(1), err[:, :2].sum(1))
