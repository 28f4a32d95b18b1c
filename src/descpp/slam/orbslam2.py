"""Run the real ORB-SLAM2 (stereo, headless) on a KITTI-layout sequence, with raw or enhanced ORB.

The binary comes from ``integrations/orbslam/orbslam2/build.sh``: ORB-SLAM2 f2e6f51 patched to
build with OpenCV 4 / GCC 12, to enhance every frame's descriptors through descpp's C++ kit when
``DESCPP_MODEL`` names a TorchScript export, to run without a viewer (``ORBSLAM2_HEADLESS=1``) and to
log every frame (``ORBSLAM2_FRAME_LOG``): tracking state, tracked map points, the milliseconds of
extraction, enhancement and the whole ``TrackStereo`` call, and the pose when tracked.
"""
from __future__ import annotations

import os
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .datasets import StereoSequence

# ORB_SLAM2::Tracking::eTrackingState
NOT_INITIALIZED, OK, LOST = 1, 2, 3


@dataclass
class ORBSLAM2Settings:
    """The ORB extractor's and tracker's options of ORB-SLAM2's settings file (its KITTI defaults)."""

    n_features: int = 2000
    scale_factor: float = 1.2
    n_levels: int = 8
    ini_th_fast: int = 20
    min_th_fast: int = 7
    th_depth: float = 35.0  # close / far points, in baselines


def write_settings(seq: StereoSequence, path: str | Path, options: ORBSLAM2Settings = ORBSLAM2Settings()) -> Path:
    """ORB-SLAM2's stereo settings file (OpenCV YAML) for the rectified sequence ``seq``."""
    import cv2

    first = cv2.imread(str(seq.left[0]), cv2.IMREAD_GRAYSCALE)
    if first is None:
        raise ValueError(f"cannot read {seq.left[0]}")
    h, w = first.shape
    dt = np.diff(seq.timestamps)
    fps = float(1.0 / np.median(dt)) if len(dt) and np.median(dt) > 0 else 10.0
    K = seq.K
    o = options
    text = f"""%YAML:1.0
# Written by descpp for {seq.name}: rectified images, no distortion.
Camera.fx: {K[0, 0]:.6f}
Camera.fy: {K[1, 1]:.6f}
Camera.cx: {K[0, 2]:.6f}
Camera.cy: {K[1, 2]:.6f}
Camera.k1: 0.0
Camera.k2: 0.0
Camera.p1: 0.0
Camera.p2: 0.0
Camera.width: {w}
Camera.height: {h}
Camera.fps: {fps:.3f}
Camera.bf: {K[0, 0] * seq.baseline:.6f}
Camera.RGB: 1
ThDepth: {o.th_depth}
ORBextractor.nFeatures: {o.n_features}
ORBextractor.scaleFactor: {o.scale_factor}
ORBextractor.nLevels: {o.n_levels}
ORBextractor.iniThFAST: {o.ini_th_fast}
ORBextractor.minThFAST: {o.min_th_fast}
Viewer.KeyFrameSize: 0.6
Viewer.KeyFrameLineWidth: 2
Viewer.GraphLineWidth: 1
Viewer.PointSize: 2
Viewer.CameraSize: 0.7
Viewer.CameraLineWidth: 3
Viewer.ViewpointX: 0
Viewer.ViewpointY: -100
Viewer.ViewpointZ: -0.1
Viewer.ViewpointF: 2000
"""
    path = Path(path)
    path.write_text(text)
    return path


@dataclass
class FrameLog:
    """ORB-SLAM2's per-frame log: (N,) state, tracked map points, extract / enhance / track ms,
    and (N, 4, 4) camera-to-world poses (NaN where not tracked)."""

    state: np.ndarray
    tracked_points: np.ndarray
    extract_ms: np.ndarray
    enhance_ms: np.ndarray
    track_ms: np.ndarray
    T_wc: np.ndarray

    @property
    def tracked(self) -> np.ndarray:
        return self.state == OK

    def segments(self) -> np.ndarray:
        """(N,) map index of every frame: a new map begins where ORB-SLAM2 re-initialises (its state
        returns to NOT_INITIALIZED after a map was tracked), as it does after a reset."""
        seg, k, seen_ok = np.zeros(len(self.state), np.int64), 0, False
        for i, s in enumerate(self.state):
            if s == OK:
                seen_ok = True
            elif s == NOT_INITIALIZED and seen_ok:
                k, seen_ok = k + 1, False
            seg[i] = k
        return seg


def read_frame_log(path: str | Path) -> FrameLog:
    rows = np.loadtxt(path, comments="#", ndmin=2)
    if rows.shape[1] != 19:
        raise ValueError(f"{path}: expected 19 columns a frame (index, time, state, points, 3 timings, 3x4 pose)")
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    T[:, :3, :] = rows[:, 7:19].reshape(-1, 3, 4)
    return FrameLog(rows[:, 2].astype(int), rows[:, 3].astype(int), rows[:, 4], rows[:, 5], rows[:, 6], T)


def run(binary: str | Path, vocabulary: str | Path, settings: str | Path, sequence_dir: str | Path,
        workdir: str | Path, model: str | Path | None = None, timeout: float = 1800.0,
        threads: int | None = None) -> tuple[FrameLog, float]:
    """Run ``stereo_kitti`` headless in ``workdir``; returns the frame log and the wall time (s).

    ``model``: a TorchScript export of the ORB preset (``descpp export --format torchscript``), or
    None for raw ORB. Raises ``RuntimeError`` with the end of ORB-SLAM2's output when it fails.
    """
    for what, p in (("ORB-SLAM2 binary", binary), ("vocabulary", vocabulary), ("settings", settings)):
        if not Path(p).is_file():
            raise FileNotFoundError(f"{what} not found: {p}")
    if model is not None and not Path(model).is_file():
        raise FileNotFoundError(f"Desc++ model not found: {model} (descpp export --format torchscript)")
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    log = workdir / "frames.txt"
    log.unlink(missing_ok=True)
    env = {k: v for k, v in os.environ.items() if k != "DESCPP_MODEL"}
    env.update(ORBSLAM2_HEADLESS="1", ORBSLAM2_FRAME_LOG=str(log.resolve()))
    if model is not None:
        env["DESCPP_MODEL"] = str(Path(model).resolve())
    if threads is not None:
        env["OMP_NUM_THREADS"] = str(threads)
    cmd = [str(Path(binary).resolve()), str(Path(vocabulary).resolve()), str(Path(settings).resolve()),
           str(Path(sequence_dir).resolve())]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=workdir, env=env, capture_output=True, text=True, timeout=timeout)
    wall = time.perf_counter() - t0
    (workdir / "stdout.txt").write_text(proc.stdout + "\n--- stderr ---\n" + proc.stderr)
    if proc.returncode != 0 or not log.is_file():
        tail = (proc.stdout + proc.stderr)[-2000:]
        raise RuntimeError(f"ORB-SLAM2 exited with {proc.returncode} on {sequence_dir}:\n{tail}")
    return read_frame_log(log), wall


def export_model(weights: str, out: str | Path, dtype: str = "fp32") -> Path:
    """The TorchScript file the patched ORB-SLAM2 loads from ``DESCPP_MODEL`` for ORB + Desc++
    with ``weights`` (``default``, a file or a registry name), in ``dtype`` (fp32 or int8)."""
    from ..api import load_model
    from ..export import export_torchscript

    if dtype not in ("fp32", "int8"):
        raise ValueError(f"ORB-SLAM2's model runs in fp32 or int8, got {dtype!r}")
    model = load_model("orb", weights)
    if dtype == "int8":
        from ..model.quantized import quantize_int8

        model = quantize_int8(model)
    return export_torchscript(model, out)


def evaluate_orbslam2(sequences, methods, vocabularies: dict[str, str | Path], binary: str | Path,
                      workdir: str | Path, runs: int = 3, options: ORBSLAM2Settings = ORBSLAM2Settings(),
                      timeout: float = 1800.0, progress: bool = True, dtype: str = "fp32") -> dict:
    """ORB-SLAM2 stereo ``runs`` times per sequence and method (the enhanced ones' network in
    ``dtype``: fp32 or int8); the schema of
    :func:`~descpp.slam.evaluate.evaluate_sequences`' results.

    ``methods``: ``orb`` or ``orb+descpp[:WEIGHTS]``; ``vocabularies[method]``: the DBoW2 text file
    each one runs with (a vocabulary built on the same kind of descriptor). ATE is over tracked
    frames, each map (ORB-SLAM2 re-initialises after a reset) aligned on its own, on the poses
    tracking reported frame by frame; the TMP is the mean of the map points tracked per frame.
    """
    from tqdm import tqdm

    from ..methods import parse_method
    from .datasets import load_kitti
    from .evaluate import segment_ate_arrays, summarise_runs

    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    models = {}
    for m in methods:
        method = parse_method(m)
        if method.extractor_name != "orb":
            raise ValueError(f"ORB-SLAM2 runs its own ORB extractor: {m!r} is not 'orb' or 'orb+descpp[:W]'")
        if m not in vocabularies:
            raise ValueError(f"no vocabulary for {m!r} (descpp vocab build --method {m})")
        safe = "".join(c if c.isalnum() else "_" for c in m)
        models[m] = export_model(method.weights, workdir / f"model_{safe}_{dtype}.pt", dtype) if method.enhanced else None
    out: dict = {"runs": runs, "system": "ORB-SLAM2 f2e6f51 (stereo_kitti, headless)", "sequences": {},
                 "vocabularies": {m: str(v) for m, v in vocabularies.items()}, "settings": options.__dict__,
                 "dtype": dtype}
    jobs = [(s, m, r) for s in sequences for m in methods for r in range(runs)]
    for s, m, r in tqdm(jobs, desc="orbslam2", disable=not progress):
        seq = load_kitti(s)
        if seq.gt_poses is None:
            raise ValueError(f"{s} has no ground-truth poses")
        settings = write_settings(seq, workdir / f"{seq.name}.yaml", options)
        run_dir = workdir / seq.name / f"{methods.index(m)}_{r}"
        log, wall = run(binary, vocabularies[m], settings, s, run_dir, models[m], timeout)
        gt = np.linalg.inv(seq.gt_poses[0]) @ seq.gt_poses[:len(log.state)]
        tracked = log.tracked
        ate, per_segment = segment_ate_arrays(log.T_wc, gt, log.segments(), tracked)
        entry = out["sequences"].setdefault(seq.name, {"frames": len(seq), "methods": {}})
        rec = entry["methods"].setdefault(m, {"ate_rmse": [], "tmp_mean_runs": [], "tracked_fraction_runs": [],
                                               "times_ms": {}, "segments_runs": [], "wall_s_runs": []})
        rec["ate_rmse"].append(ate)
        rec["segments_runs"].append(len(per_segment))
        rec["tmp_mean_runs"].append(float(log.tracked_points[tracked].mean()) if tracked.any() else 0.0)
        rec["tracked_fraction_runs"].append(float(tracked.mean()))
        rec["wall_s_runs"].append(wall)
        steps = {"extract": log.extract_ms, "enhance": log.enhance_ms,
                 "track": log.track_ms - log.extract_ms - log.enhance_ms}
        for k, v in steps.items():
            rec["times_ms"].setdefault(k, []).append(float(np.median(v[1:])))
    return summarise_runs(out, methods)
