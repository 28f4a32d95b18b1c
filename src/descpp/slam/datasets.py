"""Stereo sequences: EuRoC (ASL layout), KITTI odometry, and TUM trajectory files.

A :class:`StereoSequence` yields rectified grey stereo pairs with timestamps and carries the
rectified intrinsics ``K`` (3x3), the baseline ``b`` (metres) and, when available, ground-truth
camera-to-world poses (N, 4, 4) of the left camera.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass
class StereoSequence:
    name: str
    left: list[Path]
    right: list[Path]
    timestamps: np.ndarray            # seconds
    K: np.ndarray                     # rectified 3x3
    baseline: float                   # metres
    gt_poses: np.ndarray | None = None  # (N, 4, 4) camera-to-world, aligned with the images
    rectify: tuple | None = field(default=None, repr=False)  # (map1x, map1y, map2x, map2y)

    def __len__(self) -> int:
        return len(self.left)

    def frame(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        import cv2

        l = cv2.imread(str(self.left[i]), cv2.IMREAD_GRAYSCALE)
        r = cv2.imread(str(self.right[i]), cv2.IMREAD_GRAYSCALE)
        if l is None or r is None:
            raise ValueError(f"cannot read stereo frame {i} of {self.name}")
        if self.rectify is not None:
            m1x, m1y, m2x, m2y = self.rectify
            l = cv2.remap(l, m1x, m1y, cv2.INTER_LINEAR)
            r = cv2.remap(r, m2x, m2y, cv2.INTER_LINEAR)
        return l, r


# -- TUM -------------------------------------------------------------------------------------------
def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(x, y, z, w) unit quaternion -> 3x3 rotation."""
    x, y, z, w = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_quat()  # (x, y, z, w)


def read_tum(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """TUM trajectory ``t x y z qx qy qz qw`` -> timestamps (N,), poses (N, 4, 4)."""
    rows = [line.split() for line in Path(path).read_text().splitlines()
            if line.strip() and not line.startswith("#")]
    data = np.array(rows, np.float64).reshape(-1, 8)
    poses = np.tile(np.eye(4), (len(data), 1, 1))
    for i, r in enumerate(data):
        poses[i, :3, :3] = quat_to_matrix(r[4:8])
        poses[i, :3, 3] = r[1:4]
    return data[:, 0], poses


def write_tum(path: str | Path, timestamps: np.ndarray, poses: np.ndarray):
    lines = []
    for t, T in zip(timestamps, poses):
        q = matrix_to_quat(T[:3, :3])
        lines.append(f"{t:.6f} " + " ".join(f"{v:.9f}" for v in (*T[:3, 3], *q)))
    Path(path).write_text("\n".join(lines) + "\n")


# -- KITTI ---------------------------------------------------------------------------------------
def load_kitti(root: str | Path, sequence: str | None = None) -> StereoSequence:
    """KITTI odometry: ``root/sequences/XX/{image_0,image_1,calib.txt,times.txt}``, ``root/poses/XX.txt``.

    ``root`` may also be the sequence folder itself (poses then read from ``../../poses/XX.txt``
    or ``poses.txt`` beside it).
    """
    root = Path(root)
    seq_dir = root / "sequences" / sequence if sequence else root
    if not (seq_dir / "image_0").is_dir():
        raise FileNotFoundError(f"{seq_dir} has no image_0/ (KITTI odometry layout)")
    calib = {}
    for line in (seq_dir / "calib.txt").read_text().splitlines():
        if ":" in line:
            key, vals = line.split(":", 1)
            calib[key.strip()] = np.array(vals.split(), np.float64).reshape(3, 4)
    P0, P1 = calib["P0"], calib["P1"]
    K = P0[:, :3]
    baseline = -P1[0, 3] / P1[0, 0]
    left = sorted((seq_dir / "image_0").glob("*.png"))
    right = sorted((seq_dir / "image_1").glob("*.png"))
    if len(left) != len(right) or not left:
        raise ValueError(f"{seq_dir}: image_0 and image_1 must hold the same, non-zero number of images")
    times = np.loadtxt(seq_dir / "times.txt", ndmin=1)
    name = seq_dir.name
    gt = None
    for p in (seq_dir.parent.parent / "poses" / f"{name}.txt", seq_dir / "poses.txt"):
        if p.is_file():
            rows = np.loadtxt(p, ndmin=2).reshape(-1, 3, 4)
            gt = np.tile(np.eye(4), (len(rows), 1, 1))
            gt[:, :3, :] = rows
            break
    return StereoSequence(name, left, right, times, K, float(baseline), gt)


# -- EuRoC ---------------------------------------------------------------------------------------
def _read_sensor_yaml(path: Path) -> dict:
    import yaml

    text = path.read_text()
    if text.startswith("%YAML"):
        text = text.split("\n", 1)[1]
    return yaml.safe_load(text)


def load_euroc(root: str | Path) -> StereoSequence:
    """EuRoC ASL layout: ``root/mav0/cam{0,1}/{data.csv,data/,sensor.yaml}`` and
    ``root/mav0/state_groundtruth_estimate0/data.csv``; images are rectified with OpenCV."""
    import cv2

    root = Path(root)
    mav = root / "mav0" if (root / "mav0").is_dir() else root
    cams = []
    for c in ("cam0", "cam1"):
        s = _read_sensor_yaml(mav / c / "sensor.yaml")
        fu, fv, cu, cv_ = s["intrinsics"]
        K = np.array([[fu, 0, cu], [0, fv, cv_], [0, 0, 1]], np.float64)
        T_BS = np.array(s["T_BS"]["data"], np.float64).reshape(4, 4)
        rows = [line.split(",") for line in (mav / c / "data.csv").read_text().splitlines()
                if line and not line.startswith("#")]
        stamps = np.array([int(r[0]) for r in rows], np.int64)
        files = [mav / c / "data" / r[1].strip() for r in rows]
        cams.append((K, np.array(s["distortion_coefficients"], np.float64).reshape(1, -1), T_BS,
                     tuple(s["resolution"]), stamps, files))
    (K0, D0, T0, size, st0, f0), (K1, D1, T1, _, st1, f1) = cams
    common = np.intersect1d(st0, st1)
    left = [f0[i] for i in np.searchsorted(st0, common)]
    right = [f1[i] for i in np.searchsorted(st1, common)]
    T_10 = np.linalg.inv(T1) @ T0                       # cam0 -> cam1
    R1, R2, P1, P2, _, _, _ = cv2.stereoRectify(K0, D0, K1, D1, size, T_10[:3, :3],
                                                T_10[:3, 3].reshape(3, 1).copy(),
                                                flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
    maps = (*cv2.initUndistortRectifyMap(K0, D0, R1, P1, size, cv2.CV_32FC1),
            *cv2.initUndistortRectifyMap(K1, D1, R2, P2, size, cv2.CV_32FC1))
    baseline = -P2[0, 3] / P2[0, 0]
    gt = None
    gt_file = mav / "state_groundtruth_estimate0" / "data.csv"
    if gt_file.is_file():
        data = np.array([line.split(",")[:8] for line in gt_file.read_text().splitlines()
                         if line and not line.startswith("#")], np.float64)
        gt = np.tile(np.eye(4), (len(common), 1, 1))
        idx = np.clip(np.searchsorted(data[:, 0], common.astype(np.float64)), 0, len(data) - 1)
        R_rect_inv = np.eye(4)
        R_rect_inv[:3, :3] = R1.T   # rectified left camera -> original cam0
        for n, i in enumerate(idx):
            T_WB = np.eye(4)
            T_WB[:3, :3] = quat_to_matrix(np.r_[data[i, 5:8], data[i, 4]])  # file stores w, x, y, z
            T_WB[:3, 3] = data[i, 1:4]
            gt[n] = T_WB @ T0 @ R_rect_inv
    return StereoSequence(root.name, left, right, common / 1e9, P1[:, :3], float(baseline), gt, maps)


def load_sequence(path: str | Path) -> StereoSequence:
    """EuRoC or KITTI, recognised by the layout."""
    path = Path(path)
    if (path / "mav0").is_dir() or (path / "cam0" / "sensor.yaml").is_file():
        return load_euroc(path)
    if (path / "image_0").is_dir():
        return load_kitti(path)
    raise FileNotFoundError(f"{path}: neither EuRoC (mav0/cam0) nor KITTI (image_0/) layout")
