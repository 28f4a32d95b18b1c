"""Features computed elsewhere (SuperPoint, ALIKE, ...), read from hloc-style files.

Desc++ needs, per image: ``keypoints`` (N, 2) pixels in the OpenCV convention, ``descriptors``
(N, D) float (256 for SuperPoint, 128 for ALIKE; L2-normalised), ``keypoint_scores`` (N,) the
detector's scores, and ``image_size`` (W, H).

Accepted files:
- HDF5 in hloc's layout (``features.h5``): one group per image name (e.g. ``i_ajuntament/1.ppm``)
  with datasets ``keypoints`` (N, 2), ``descriptors`` (D, N) — hloc stores them transposed —,
  ``scores`` (N,) and ``image_size`` (2,) as (W, H). hloc's keypoints use COLMAP's convention
  (top-left pixel centre at (0.5, 0.5)) and are shifted by -0.5 here.
- ``.npz`` per image with ``keypoints``, ``descriptors`` (N, D), ``scores`` or
  ``keypoint_scores``, ``image_size``, already in the OpenCV convention.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np


def _finish(kp, desc, scores, size, name) -> dict:
    kp = np.asarray(kp, np.float32).reshape(-1, 2)
    desc = np.asarray(desc, np.float32)
    if desc.ndim != 2 or desc.shape[0] != len(kp):
        raise ValueError(f"{name}: {len(kp)} keypoints but descriptors of shape {desc.shape}")
    scores = np.ones(len(kp), np.float32) if scores is None else np.asarray(scores, np.float32).reshape(-1)
    if len(scores) != len(kp):
        raise ValueError(f"{name}: {len(kp)} keypoints but {len(scores)} scores")
    return {"keypoints": kp, "descriptors": desc, "keypoint_scores": scores,
            "image_size": np.asarray(size, np.int64).reshape(2)}


def load_features(path: str | Path, name: str | None = None) -> dict:
    """Features of one image from an ``.npz`` file, or of image ``name`` from an hloc ``.h5``."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"feature file not found: {path}")
    if path.suffix == ".npz":
        with np.load(path, allow_pickle=False) as z:
            scores = z["keypoint_scores"] if "keypoint_scores" in z.files else z.get("scores")
            return _finish(z["keypoints"], z["descriptors"], scores, z["image_size"], path.name)
    if path.suffix in (".h5", ".hdf5"):
        import h5py

        with h5py.File(path, "r") as f:
            if name is None or name not in f:
                raise KeyError(f"{path} has no features for image {name!r}")
            g = f[name]
            desc = np.asarray(g["descriptors"])
            kp = np.asarray(g["keypoints"]) - 0.5
            if desc.shape[0] != len(kp) and desc.shape[1] == len(kp):
                desc = desc.T  # hloc stores (D, N)
            scores = np.asarray(g["scores"]) if "scores" in g else None
            size = np.asarray(g["image_size"]) if "image_size" in g else g.attrs.get("image_size")
            if size is None:
                raise ValueError(f"{path}:{name} has no image_size")
            return _finish(kp, desc, scores, size, f"{path}:{name}")
    raise ValueError(f"{path}: expected an .npz or an hloc .h5 feature file")


class PrecomputedFeatures:
    """An "extractor" that looks features up by image path relative to ``root``.

    ``source`` is an hloc ``.h5`` file (keys = relative image paths) or a folder of ``.npz`` files
    mirroring the image tree (``<rel path>.npz``).
    """

    takes_path = True

    def __init__(self, source: str | Path, root: str | Path):
        self.source, self.root = Path(source), Path(root)

    def __call__(self, image_path: str | Path) -> dict:
        rel = Path(image_path).resolve().relative_to(self.root.resolve()).as_posix()
        if self.source.is_dir():
            return load_features(self.source / f"{rel}.npz")
        return load_features(self.source, rel)
