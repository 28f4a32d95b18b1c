"""Absolute trajectory error with SE(3) Umeyama alignment (evo when installed, else our own)."""
from __future__ import annotations

import importlib.util

import numpy as np


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = False):
    """R, t, s minimising ||dst - (s R src + t)|| over (N, 3) point sets (Umeyama 1991)."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    cov = b.T @ a / len(src)
    U, S, Vt = np.linalg.svd(cov)
    E = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        E[2, 2] = -1
    R = U @ E @ Vt
    s = float(np.trace(np.diag(S) @ E) / a.var(0).sum()) if with_scale else 1.0
    t = mu_d - s * R @ mu_s
    return R, t, s


def ate_rmse(estimate: np.ndarray, reference: np.ndarray, use_evo: bool | None = None) -> float:
    """ATE RMSE (metres) of camera positions after SE(3) alignment; (N, 4, 4) camera-to-world poses."""
    if use_evo is None:
        use_evo = importlib.util.find_spec("evo") is not None
    if use_evo:
        return _ate_evo(estimate, reference)
    p, q = estimate[:, :3, 3], reference[:, :3, 3]
    R, t, _ = umeyama(p, q)
    return float(np.sqrt(((p @ R.T + t - q) ** 2).sum(1).mean()))


def _ate_evo(estimate, reference) -> float:
    from evo.core import metrics
    from evo.core.trajectory import PoseTrajectory3D

    stamps = np.arange(len(estimate), dtype=np.float64)
    est = PoseTrajectory3D(poses_se3=list(estimate), timestamps=stamps)
    ref = PoseTrajectory3D(poses_se3=list(reference), timestamps=stamps)
    est.align(ref, correct_scale=False)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    return float(ape.get_statistic(metrics.StatisticsType.rmse))
