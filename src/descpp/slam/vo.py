"""A stereo visual odometry front end in ORB-SLAM2's image (Tracking + a sliding local map).

This module tracks and maps; stereo matching is in :mod:`.stereo`, pose optimisation and bundle
adjustment in :mod:`.optimize`.

Per frame: ORB (ORB-SLAM2-style) on left and right, optionally enhanced by Desc++; stereo matching
along rows by Hamming distance with sub-pixel SAD refinement; a constant-velocity prediction;
map points of the local map searched by projection (Hamming TH_HIGH 100 / TH_LOW 50, ratio 0.9);
motion-only pose optimisation with a Huber kernel and chi-square outlier rejection (4 rounds, as
ORB-SLAM's PoseOptimization); keyframes when tracking weakens; local bundle adjustment over a
sliding window of keyframes (scipy's sparse least squares); relocalisation by descriptor matching
+ PnP RANSAC, else a "lost" frame. TMP = map points associated after optimisation (inliers).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..features.orbslam import ORBSlamExtractor
from ..matching import match
from .geometry import project_stereo
from .optimize import CHI2_STEREO, bundle_adjust, optimize_pose
from .stereo import stereo_match


@dataclass
class VOConfig:
    n_features: int = 1000
    th_high: int = 100
    th_low: int = 50
    ratio: float = 0.9
    search_radius: float = 15.0
    max_depth_baselines: float = 40.0   # ORB-SLAM's thDepth: close points are < 40 baselines
    keyframe_ratio: float = 0.75        # new keyframe when tracking falls below 75 % of the reference
    max_frames_between_keyframes: int = 10
    window: int = 5                     # keyframes in the local bundle adjustment
    min_inliers: int = 15
    new_map_after: int = 3              # lost frames in a row before a new map starts (ORB-SLAM3's Atlas)
    new_map_min_points: int = 100       # stereo points a frame needs to start one


@dataclass
class MapPoint:
    xyz: np.ndarray
    descriptor: np.ndarray
    observations: int = 1


@dataclass
class Keyframe:
    T_cw: np.ndarray
    frame: int
    obs: list = field(default_factory=list)   # (point id, u, v, u_right or nan, octave)
    tracked: int = 0


@dataclass
class FrameResult:
    index: int
    T_wc: np.ndarray
    tmp: int
    state: str                 # "ok", "relocalised", "lost", "new_map"
    times: dict
    segment: int = 0           # which map the frame was tracked in (a new one after a loss)


class StereoVO:
    def __init__(self, K: np.ndarray, baseline: float, config: VOConfig = VOConfig(), enhancer=None):
        self.K, self.b, self.cfg, self.enhancer = K, baseline, config, enhancer
        self.extractor = ORBSlamExtractor(n_features=config.n_features)
        self.points: dict[int, MapPoint] = {}
        self.keyframes: list[Keyframe] = []
        self.next_id = 0
        self.T_cw: np.ndarray | None = None
        self.velocity = np.eye(4)
        self.frames_since_kf = 0
        self.segment = 0
        self.lost_run = 0

    # -- per-frame features ---------------------------------------------------------------------
    def features(self, left, right, times):
        t0 = time.perf_counter()
        fl, fr = self.extractor(left), self.extractor(right)
        t1 = time.perf_counter()
        if self.enhancer is not None:
            fl, fr = self.enhancer.enhance_many([fl, fr])  # one padded forward where that is faster
        t2 = time.perf_counter()
        ur = stereo_match(fl, fr, left, right, self.K[0, 0], (self.cfg.th_high + self.cfg.th_low) / 2)
        times.update(extract=t1 - t0, enhance=t2 - t1, stereo=time.perf_counter() - t2)
        return fl, ur

    # -- tracking -------------------------------------------------------------------------------
    def _local_point_ids(self) -> list[int]:
        ids = {pid for kf in self.keyframes[-self.cfg.window * 2:] for pid, *_ in kf.obs}
        return [p for p in ids if p in self.points]

    def search_by_projection(self, T_cw, feats, ids, radius):
        """Matches (point id, keypoint index) of map points projected into the frame."""
        from scipy.spatial import cKDTree

        kp = feats["keypoints"]
        if not ids or len(kp) == 0:
            return []
        X = np.stack([self.points[p].xyz for p in ids])
        proj, z = project_stereo(T_cw, X, self.K, self.b)
        visible = np.nonzero((z > 0) & np.isfinite(proj[:, :2]).all(1))[0]
        if len(visible) == 0:
            return []
        cands = cKDTree(kp).query_ball_point(proj[visible, :2], r=radius, p=np.inf)
        rows = np.repeat(visible, [len(c) for c in cands])
        cols = np.fromiter((k for c in cands for k in c), np.int64, count=len(rows))
        if len(rows) == 0:
            return []
        D = np.stack([self.points[ids[m]].descriptor for m in rows]).view(np.uint64)
        F = np.ascontiguousarray(feats["descriptors"][cols]).view(np.uint64)
        dist = np.bitwise_count(D ^ F).sum(1)
        taken: dict[int, tuple[int, int]] = {}
        start = 0
        for m, c in zip(visible, cands):
            if not c:
                continue
            d = dist[start:start + len(c)]
            start += len(c)
            order = np.argsort(d, kind="stable")
            best = d[order[0]]
            second = d[order[1]] if len(c) > 1 else np.inf
            if best > self.cfg.th_high or not best < self.cfg.ratio * second:
                continue
            k = c[order[0]]
            if k not in taken or best < taken[k][0]:
                taken[k] = (best, ids[m])
        return [(pid, k) for k, (_, pid) in taken.items()]

    def optimize_pose(self, T_cw, matches, feats, ur):
        """Motion-only BA of the frame against its matches (point id, keypoint index); returns the
        pose and the inlier matches."""
        if len(matches) < 3:
            return T_cw, []
        X = np.stack([self.points[p].xyz for p, _ in matches])
        k = np.array([i for _, i in matches])
        obs = np.c_[feats["keypoints"][k], ur[k]]
        T, inlier = optimize_pose(T_cw, X, obs, 1.0 / feats["scales"][k], self.K, self.b)
        return T, [m for m, ok in zip(matches, inlier) if ok]

    def relocalise(self, feats, ur):
        import cv2

        ids = list(self.points)
        if len(ids) < 10 or len(feats["keypoints"]) < 10:
            return None
        D = np.stack([self.points[p].descriptor for p in ids])
        _, idxs = match(D, feats["descriptors"], mutual=True, ratio=0.75)
        if len(idxs) < 10:
            return None
        X = np.stack([self.points[ids[i]].xyz for i in idxs[:, 0]])
        ok, rvec, tvec, inl = cv2.solvePnPRansac(X, feats["keypoints"][idxs[:, 1]].astype(np.float64),
                                                 self.K, None, reprojectionError=4.0, iterationsCount=200)
        if not ok or inl is None or len(inl) < 30:
            return None
        T = np.eye(4)
        T[:3, :3] = cv2.Rodrigues(rvec)[0]
        T[:3, 3] = tvec.ravel()
        matches = [(ids[idxs[i, 0]], int(idxs[i, 1])) for i in inl.ravel()]
        return self.optimize_pose(T, matches, feats, ur)

    # -- mapping --------------------------------------------------------------------------------
    def add_keyframe(self, index, T_cw, feats, ur, matches):
        kf = Keyframe(T_cw.copy(), index, tracked=len(matches))
        matched = {k for _, k in matches}
        for pid, k in matches:
            kp = feats["keypoints"][k]
            kf.obs.append((pid, kp[0], kp[1], ur[k], feats["scales"][k]))
            self.points[pid].observations += 1
        T_wc = np.linalg.inv(T_cw)
        max_z = self.cfg.max_depth_baselines * self.b
        for k in np.nonzero(np.isfinite(ur))[0]:
            if k in matched:
                continue
            disp = feats["keypoints"][k, 0] - ur[k]
            if disp <= 0:
                continue
            z = self.K[0, 0] * self.b / disp
            if z > max_z:
                continue
            u, v = feats["keypoints"][k]
            Xc = np.array([(u - self.K[0, 2]) * z / self.K[0, 0], (v - self.K[1, 2]) * z / self.K[1, 1], z])
            pid = self.next_id
            self.next_id += 1
            self.points[pid] = MapPoint(T_wc[:3, :3] @ Xc + T_wc[:3, 3], feats["descriptors"][k].copy())
            kf.obs.append((pid, u, v, ur[k], feats["scales"][k]))
        self.keyframes.append(kf)
        self.frames_since_kf = 0

    def local_bundle_adjustment(self):
        """Poses of the window's keyframes (the oldest fixed) and their points; then the points
        whose error stays large in any window keyframe are culled."""
        kfs = self.keyframes[-self.cfg.window:]
        if len(kfs) < 2:
            return
        pids = sorted({pid for kf in kfs for pid, *_ in kf.obs if pid in self.points})
        col = {p: i for i, p in enumerate(pids)}
        obs = [(ki, col[pid], u, v, urr, s) for ki, kf in enumerate(kfs)
               for pid, u, v, urr, s in kf.obs if pid in col]
        if len(obs) < 10:
            return
        poses, X, chi2 = bundle_adjust(
            [kf.T_cw for kf in kfs], np.stack([self.points[p].xyz for p in pids]),
            np.array([o[0] for o in obs]), np.array([o[1] for o in obs]),
            np.array([o[2:5] for o in obs], np.float64), 1.0 / np.array([o[5] for o in obs]), self.K, self.b)
        for kf, T in zip(kfs[1:], poses[1:]):
            kf.T_cw = T
        for p, xyz in zip(pids, X):
            self.points[p].xyz = xyz
        for i in np.nonzero(chi2 > 4 * CHI2_STEREO)[0]:
            self.points.pop(pids[obs[i][1]], None)

    # -- one frame ------------------------------------------------------------------------------
    def track(self, index: int, left: np.ndarray, right: np.ndarray) -> FrameResult:
        times: dict = {}
        feats, ur = self.features(left, right, times)
        t0 = time.perf_counter()
        state = "ok"
        if self.T_cw is None:
            self.T_cw = np.eye(4)
            self.add_keyframe(index, self.T_cw, feats, ur, [])
            times.update(track=time.perf_counter() - t0, local_ba=0.0)
            return FrameResult(index, np.eye(4), 0, "ok", times, self.segment)
        prev = self.T_cw
        pred = self.velocity @ prev
        ids = self._local_point_ids()
        T, inl = self.optimize_pose(pred, self.search_by_projection(pred, feats, ids, self.cfg.search_radius), feats, ur)
        if len(inl) < self.cfg.min_inliers:
            T, inl = self.optimize_pose(pred, self.search_by_projection(pred, feats, ids, 2 * self.cfg.search_radius),
                                        feats, ur)
        if len(inl) >= self.cfg.min_inliers:
            # Track the local map: project again from the optimised pose (tighter window).
            T, inl = self.optimize_pose(T, self.search_by_projection(T, feats, ids, self.cfg.search_radius / 2),
                                        feats, ur)
        if len(inl) < self.cfg.min_inliers:
            reloc = self.relocalise(feats, ur)
            if reloc is not None and len(reloc[1]) >= self.cfg.min_inliers:
                T, inl = reloc
                state = "relocalised"
            else:
                T, inl, state = pred, [], "lost"
        self.lost_run = self.lost_run + 1 if state == "lost" else 0
        if self.lost_run >= self.cfg.new_map_after and np.isfinite(ur).sum() >= self.cfg.new_map_min_points:
            return self.start_new_map(index, pred, feats, ur, times, t0)
        self.velocity = T @ np.linalg.inv(prev) if state != "lost" else self.velocity
        self.T_cw = T
        self.frames_since_kf += 1
        times["track"] = time.perf_counter() - t0
        t1 = time.perf_counter()
        ref = self.keyframes[-1].tracked if self.keyframes else 0
        need_kf = state != "lost" and (len(inl) < self.cfg.keyframe_ratio * max(ref, 1) or len(inl) < 100
                                       or self.frames_since_kf >= self.cfg.max_frames_between_keyframes)
        if need_kf:
            self.add_keyframe(index, T, feats, ur, inl)
            self.local_bundle_adjustment()
            self.T_cw = self.keyframes[-1].T_cw
        times["local_ba"] = time.perf_counter() - t1
        return FrameResult(index, np.linalg.inv(self.T_cw), len(inl), state, times, self.segment)

    def start_new_map(self, index, T_cw, feats, ur, times, t0) -> FrameResult:
        """Tracking stayed lost: keep the old map aside and start a new one from this stereo frame.

        The new map's frame is tied to the old one only through the last predicted pose, so its
        trajectory is a separate segment (evaluated with its own alignment).
        """
        self.points, self.keyframes = {}, []
        self.segment += 1
        self.lost_run, self.frames_since_kf = 0, 0
        self.velocity = np.eye(4)
        self.T_cw = T_cw
        self.add_keyframe(index, T_cw, feats, ur, [])
        times.update(track=time.perf_counter() - t0, local_ba=0.0)
        return FrameResult(index, np.linalg.inv(T_cw), 0, "new_map", times, self.segment)


def run_sequence(seq, enhancer=None, config: VOConfig = VOConfig(), seed: int | None = None,
                 noise: float = 0.0, progress: bool = False, max_frames: int | None = None):
    """Track a whole :class:`StereoSequence`; ``seed``/``noise`` add sensor noise for repeated runs."""
    from tqdm import tqdm

    vo = StereoVO(seq.K, seq.baseline, config, enhancer)
    rng = np.random.default_rng(seed)
    results = []
    n = len(seq) if max_frames is None else min(len(seq), max_frames)
    for i in tqdm(range(n), disable=not progress, desc=seq.name, leave=False):
        left, right = seq.frame(i)
        if noise > 0:
            left = np.clip(left + rng.normal(0, noise, left.shape), 0, 255).astype(np.uint8)
            right = np.clip(right + rng.normal(0, noise, right.shape), 0, 255).astype(np.uint8)
        results.append(vo.track(i, left, right))
    return results
