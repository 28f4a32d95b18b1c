"""A stereo visual odometry front end in ORB-SLAM2's image (Tracking + a sliding local map).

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
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix

from ..features.orbslam import ORBSlamExtractor
from ..matching import hamming_distances, match
from .geometry import project_stereo, se3_from_vec, vec_from_se3

CHI2_MONO, CHI2_STEREO = 5.991, 7.815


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
        ur = self.stereo_match(fl, fr, left, right)
        times.update(extract=t1 - t0, enhance=t2 - t1, stereo=time.perf_counter() - t2)
        return fl, ur

    def stereo_match(self, fl, fr, left, right) -> np.ndarray:
        """Right-image x of every left keypoint (nan when unmatched), ORB-SLAM's ComputeStereoMatches."""
        kl, kr = fl["keypoints"], fr["keypoints"]
        ur = np.full(len(kl), np.nan)
        if len(kl) == 0 or len(kr) == 0:
            return ur
        dist = hamming_distances(fl["descriptors"], fr["descriptors"]).astype(np.float64)
        band = 2.0 * fl["scales"][:, None]
        dx = kl[:, 0:1] - kr[None, :, 0]
        max_disp = self.K[0, 0]  # disparity of a point one baseline away
        ok = (np.abs(kl[:, 1:2] - kr[None, :, 1]) <= band) & (dx >= 0) & (dx <= max_disp) & \
            (np.abs(fl["octaves"][:, None] - fr["octaves"][None]) <= 1)
        dist[~ok] = np.inf
        j = dist.argmin(1)
        best = dist[np.arange(len(kl)), j]
        thr = (self.cfg.th_high + self.cfg.th_low) / 2
        for i in np.nonzero(best < thr)[0]:
            ur[i] = self._refine(left, right, kl[i], kr[j[i], 0])
        return ur

    @staticmethod
    def _refine(left, right, pl, xr, w: int = 5, search: int = 5) -> float:
        x, y = int(round(pl[0])), int(round(pl[1]))
        xr0 = int(round(xr))
        h, wid = left.shape
        if y - w < 0 or y + w >= h or x - w < 0 or x + w >= wid or xr0 - w - search < 0 or xr0 + w + search >= wid:
            return np.nan
        patch = left[y - w:y + w + 1, x - w:x + w + 1].astype(np.float32)
        patch = patch - patch[w, w]
        sads = []
        for d in range(-search, search + 1):
            c = right[y - w:y + w + 1, xr0 + d - w:xr0 + d + w + 1].astype(np.float32)
            sads.append(np.abs(patch - (c - c[w, w])).sum())
        k = int(np.argmin(sads))
        if k == 0 or k == 2 * search:
            return np.nan
        s0, s1, s2 = sads[k - 1], sads[k], sads[k + 1]
        denom = 2 * (s0 + s2 - 2 * s1)
        delta = (s0 - s2) / denom if denom > 0 else 0.0
        if abs(delta) > 1:
            return np.nan
        return xr0 + (k - search) + delta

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
        """Motion-only BA, 4 rounds with outlier rejection; returns pose and inlier matches."""
        if len(matches) < 3:
            return T_cw, []
        X = np.stack([self.points[p].xyz for p, _ in matches])
        k = np.array([i for _, i in matches])
        obs = np.c_[feats["keypoints"][k], ur[k]]
        stereo = np.isfinite(obs[:, 2])
        inv_sigma = 1.0 / feats["scales"][k]
        inlier = np.ones(len(matches), bool)
        x = vec_from_se3(T_cw)
        for _ in range(4):
            def residual(v, sel=inlier):
                p, _ = project_stereo(se3_from_vec(v), X[sel], self.K, self.b)
                r = (p - np.nan_to_num(obs[sel])) * inv_sigma[sel, None]
                r[~stereo[sel], 2] = 0.0
                return np.nan_to_num(r.ravel(), nan=1e3, posinf=1e3, neginf=-1e3)
            if inlier.sum() < 3:
                break
            x = least_squares(residual, x, loss="huber", f_scale=np.sqrt(CHI2_STEREO), max_nfev=20).x
            p, z = project_stereo(se3_from_vec(x), X, self.K, self.b)
            e = ((p - np.nan_to_num(obs)) * inv_sigma[:, None]) ** 2
            chi2 = np.where(stereo, e.sum(1), e[:, :2].sum(1))
            inlier = (chi2 < np.where(stereo, CHI2_STEREO, CHI2_MONO)) & (z > 0)
        return se3_from_vec(x), [m for m, ok in zip(matches, inlier) if ok]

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
        """Poses of the window's keyframes (the oldest fixed) and their points, sparse LM + Huber."""
        kfs = self.keyframes[-self.cfg.window:]
        if len(kfs) < 2:
            return
        pids = sorted({pid for kf in kfs for pid, *_ in kf.obs if pid in self.points})
        col = {p: i for i, p in enumerate(pids)}
        obs = [(ki, col[pid], u, v, urr, s) for ki, kf in enumerate(kfs)
               for pid, u, v, urr, s in kf.obs if pid in col]
        if len(obs) < 10:
            return
        ki = np.array([o[0] for o in obs])
        pi = np.array([o[1] for o in obs])
        meas = np.array([o[2:5] for o in obs], np.float64)
        stereo = np.isfinite(meas[:, 2])
        inv_s = 1.0 / np.array([o[5] for o in obs])
        n_pose = len(kfs) - 1
        x0 = np.r_[np.concatenate([vec_from_se3(kf.T_cw) for kf in kfs[1:]]) if n_pose else [],
                   np.concatenate([self.points[p].xyz for p in pids])]
        fixed = kfs[0].T_cw

        def unpack(x):
            poses = [fixed] + [se3_from_vec(x[6 * i:6 * i + 6]) for i in range(n_pose)]
            return poses, x[6 * n_pose:].reshape(-1, 3)

        def residual(x):
            poses, X = unpack(x)
            r = np.zeros((len(obs), 3))
            for k, T in enumerate(poses):
                sel = ki == k
                if sel.any():
                    p, _ = project_stereo(T, X[pi[sel]], self.K, self.b)
                    r[sel] = p - np.nan_to_num(meas[sel])
            r[~stereo, 2] = 0.0
            return np.nan_to_num((r * inv_s[:, None]).ravel(), nan=1e3, posinf=1e3, neginf=-1e3)

        sparsity = lil_matrix((3 * len(obs), len(x0)), dtype=np.uint8)
        rows = np.arange(len(obs))
        for c in range(3):
            for j in range(3):
                sparsity[3 * rows + c, 6 * n_pose + 3 * pi + j] = 1
            for k in range(1, n_pose + 1):
                sel = rows[ki == k]
                for j in range(6):
                    sparsity[3 * sel + c, 6 * (k - 1) + j] = 1
        sol = least_squares(residual, x0, jac_sparsity=sparsity, loss="huber", f_scale=np.sqrt(CHI2_STEREO),
                            max_nfev=15, x_scale="jac", method="trf")
        poses, X = unpack(sol.x)
        for kf, T in zip(kfs[1:], poses[1:]):
            kf.T_cw = T
        for p, xyz in zip(pids, X):
            self.points[p].xyz = xyz
        # Cull points whose error stays large in any window keyframe.
        err = (sol.fun.reshape(-1, 3) ** 2)
        chi2 = np.where(stereo, err.sum(1), err[:, :2].sum(1))
        for i in np.nonzero(chi2 > 4 * CHI2_STEREO)[0]:
            self.points.pop(pids[pi[i]], None)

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
