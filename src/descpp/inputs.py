"""Network inputs from an extractor's output: validation, normalised geometry, Z-order.

Shared by inference (:class:`descpp.Enhancer`) and training, so both feed the network alike.
"""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np
import torch

from .binary import unpack_bits
from .config import ModelConfig
from .zorder import inverse_permutation, zorder_permutation


def generated_inputs(config: ModelConfig, n: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Network-ready inputs for ``n`` made-up keypoints, the same for the same ``seed``: (n, D)
    descriptors (signs for binary presets, unit vectors otherwise) and (n, G) geometry uniform in
    [-0.5, 0.5), the range of normalised positions. For timing, tracing and agreement checks."""
    g = torch.Generator().manual_seed(seed)
    d = torch.randn(n, config.descriptor_dim, generator=g)
    d = d.sign() if config.binary else torch.nn.functional.normalize(d, dim=-1)
    return d, torch.rand(n, len(config.geometry), generator=g) - 0.5


def normalize_keypoints(xy: np.ndarray, image_size) -> np.ndarray:
    """SuperGlue-style ``(p - c) / (0.7 * max(W, H))`` with ``c = (W/2, H/2)``, in float32."""
    w, h = float(image_size[0]), float(image_size[1])
    xy = np.asarray(xy, dtype=np.float32)
    return (xy - np.array([w / 2, h / 2], np.float32)) / np.float32(0.7 * max(w, h))


LOCAL_NEIGHBOURS = 16


def orientation_low(config: ModelConfig) -> float:
    """Lower end of the preset's orientation range: ORB gives [0, 2 pi), SIFT [-pi, pi)."""
    return 0.0 if config.preset == "orb" else -np.pi


def local_frame_geometry(xy: np.ndarray, scales: np.ndarray, oris: np.ndarray, low: float = 0.0,
                         k: int = LOCAL_NEIGHBOURS) -> np.ndarray:
    """Each keypoint's neighbourhood in its own frame: (N, 4) float32 columns x, y, scale, orientation.

    With the ``k`` nearest other keypoints (pixel distance; all others when fewer): x, y are the
    mean offset to them, turned by minus the keypoint's orientation and divided by their mean
    distance, times 0.5 (within [-0.5, 0.5], the range of normalised image positions); scale is
    the keypoint's scale over the neighbours' median; orientation is the direction of the mean
    of the neighbours' orientations relative to its own, in ``[low, low + 2 pi)``. A roll, zoom or
    shift of the image moves every position, scale and orientation alike and changes none of
    these, so a network fed them keeps the extractor's invariances, as far as the same
    neighbours are detected. ``xy`` (N, 2) pixels, ``scales`` (N,), ``oris`` (N,) radians.
    """
    from scipy.spatial import cKDTree

    n = len(xy)
    out = np.zeros((n, 4), np.float32)
    out[:, 2] = 1.0
    out[:, 3] = np.mod(-low, 2 * np.pi) + low
    k = min(k, n - 1)
    if k < 1:
        return out
    xy = np.asarray(xy, np.float64)
    _, idx = cKDTree(xy).query(xy, k=k + 1)
    # drop each keypoint itself, wherever ties with duplicates put it among its k + 1 nearest
    others = idx != np.arange(n)[:, None]
    idx = np.take_along_axis(idx, np.argsort(~others, axis=1, kind="stable")[:, :k], axis=1)
    offset = xy[idx] - xy[:, None, :]                                     # (N, k, 2)
    mean_dist = np.linalg.norm(offset, axis=2).mean(axis=1)
    v = offset.mean(axis=1) / np.maximum(mean_dist, 1e-6)[:, None]
    c, s = np.cos(oris), np.sin(oris)
    out[:, 0] = 0.5 * (c * v[:, 0] + s * v[:, 1])
    out[:, 1] = 0.5 * (-s * v[:, 0] + c * v[:, 1])
    out[:, 2] = scales / np.maximum(np.median(scales[idx], axis=1), 1e-12)
    rel = np.exp(1j * (oris[idx] - oris[:, None])).mean(axis=1)
    out[:, 3] = np.mod(np.angle(rel) - low, 2 * np.pi) + low
    return out


def prepare_inputs(config: ModelConfig, features: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validate raw features and make the network inputs.

    Returns ``desc`` (N, D) float32 (±1 for binary presets), ``geo`` (N, G) float32 normalised
    geometry, both in Z-order, and ``perm`` (N,) int64 with ``sorted = original[perm]``.
    """
    for key in ("keypoints", "descriptors", "image_size"):
        if key not in features:
            raise ValueError(f"features[{key!r}] is missing")
    xy = as_numpy(features["keypoints"], "keypoints").astype(np.float32)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"keypoints must be (N, 2), got shape {xy.shape}")
    n = xy.shape[0]
    size = np.asarray(as_numpy(features["image_size"], "image_size"), dtype=np.float64).reshape(-1)
    if size.shape != (2,) or not (size > 0).all():
        raise ValueError(f"image_size must be (W, H) > 0, got {size.tolist()}")
    _check_inside(xy, size)
    desc = _network_descriptors(config, as_numpy(features["descriptors"], "descriptors"), n)
    xy = xy + np.float32(config.pixel_offset)
    columns = _geometry_columns(config, features, n)
    if config.geometry_frame == "local":  # the config guarantees the columns scale, orientation
        geo = local_frame_geometry(xy, *columns, low=orientation_low(config))
    else:
        geo = np.concatenate([normalize_keypoints(xy, size).reshape(n, 2), *(c[:, None] for c in columns)],
                             axis=1)
    perm = zorder_permutation(xy)
    return desc[perm], geo[perm], perm


def _check_inside(xy: np.ndarray, size: np.ndarray):
    """Keypoints (N, 2) must lie on the image of ``size`` (W, H). One pixel of slack on each side
    admits both pixel conventions (centre of the top-left pixel at 0 or at 0.5); anything further
    out means the keypoints and ``image_size`` do not belong together, and the network's
    normalised positions would silently be wrong."""
    outside = (xy < -1.0).any(axis=1) | (xy[:, 0] > size[0]) | (xy[:, 1] > size[1])
    if outside.any():
        i = int(np.flatnonzero(outside)[0])
        raise ValueError(f"{int(outside.sum())} of {len(xy)} keypoints lie outside the "
                         f"{size[0]:g} x {size[1]:g} image (e.g. #{i} at ({xy[i, 0]:g}, {xy[i, 1]:g})); "
                         "is image_size (W, H) the size of the image they were detected on?")


_COLUMN_KEYS = {"scale": "scales", "orientation": "oris", "score": "keypoint_scores"}


def _geometry_columns(config: ModelConfig, features: Mapping[str, Any], n: int) -> list[np.ndarray]:
    cols = []
    for col in config.geometry[2:]:
        key = _COLUMN_KEYS[col]
        if key not in features:
            raise ValueError(f"preset {config.preset!r} needs features[{key!r}] ({col})")
        v = as_numpy(features[key], key).astype(np.float32).reshape(-1)
        if v.shape[0] != n:
            raise ValueError(f"features[{key!r}] has {v.shape[0]} rows, keypoints have {n}")
        cols.append(v)
    return cols


def _network_descriptors(config: ModelConfig, desc: np.ndarray, n: int) -> np.ndarray:
    if desc.ndim != 2 or desc.shape[0] != n:
        raise ValueError(f"descriptors must be (N={n}, width), got shape {desc.shape}")
    if config.binary:
        if desc.dtype != np.uint8:
            raise TypeError(f"preset {config.preset!r} takes packed uint8 descriptors, got {desc.dtype}")
        if desc.shape[1] != config.descriptor_bytes:
            raise ValueError(f"preset {config.preset!r} takes {config.descriptor_bytes} bytes per "
                             f"descriptor, got {desc.shape[1]}")
        return unpack_bits(desc)
    if not np.issubdtype(desc.dtype, np.floating):
        raise TypeError(f"preset {config.preset!r} takes float descriptors, got {desc.dtype}")
    if desc.shape[1] != config.descriptor_dim:
        raise ValueError(f"preset {config.preset!r} takes {config.descriptor_dim}-d descriptors, "
                         f"got {desc.shape[1]}")
    return desc.astype(np.float32)


def as_numpy(x: Any, name: str) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    arr = np.asarray(x)
    if arr.dtype == object:
        raise TypeError(f"features[{name!r}] is not a numeric array")
    if np.issubdtype(arr.dtype, np.floating) and not np.isfinite(arr).all():
        raise ValueError(f"features[{name!r}] contains NaN or inf")
    return arr


def roll_geometry(geo, config, theta: float):
    """Image-frame geometry inputs (..., G), numpy or torch, as a camera rolled by ``theta`` radians
    about the image centre gives them: positions turned about the centre (the origin of normalised
    positions), ``orientation`` columns plus theta, wrapped as the preset's extractor gives them
    (ORB [0, 2 pi), SIFT [-pi, pi)); other columns as they are. Same kind out as in."""
    if config.geometry_frame != "image":
        raise ValueError(f"a roll of the keypoint frame is defined for image-frame inputs, not "
                         f"{config.geometry_frame!r} ones (they do not move with a roll)")
    c, s = float(np.cos(theta)), float(np.sin(theta))
    if isinstance(geo, torch.Tensor):
        out, rot = geo.clone(), geo.new_tensor([[c, s], [-s, c]])
    else:
        out, rot = np.array(geo, np.float32, copy=True), np.array([[c, s], [-s, c]], np.float32)
    out[..., :2] = geo[..., :2] @ rot
    if "orientation" in config.geometry:
        j, low = config.geometry.index("orientation"), orientation_low(config)
        out[..., j] = (geo[..., j] + (theta - low)) % (2 * np.pi) + low
    return out


def jitter_geometry(geo: np.ndarray, config, rng: np.random.Generator) -> np.ndarray:
    """The geometry inputs (N, G) of one view under a random similarity of the keypoint frame:
    positions rotated about the image centre by theta (uniform over the circle), scaled by s
    (log-uniform in [1/1.5, 1.5]) and shifted by up to 0.1; ``scale`` columns times s,
    ``orientation`` columns plus theta (:func:`roll_geometry`). The image content stays as it is,
    so a network that reads absolute position, orientation or scale sees the same keypoints under
    other coordinates: training on it teaches that they carry no information (ORB and SIFT are
    invariant to them by construction). Inputs in the ``local`` frame are unchanged by any such
    move, so they are returned as they are."""
    if config.geometry_frame == "local":
        return geo.copy()
    theta = rng.uniform(-np.pi, np.pi)
    s = float(np.exp(rng.uniform(-np.log(1.5), np.log(1.5))))
    out = roll_geometry(geo, config, theta)
    out[:, :2] = s * out[:, :2] + rng.uniform(-0.1, 0.1, 2)
    for j, name in enumerate(config.geometry[2:], start=2):
        if name == "scale":
            out[:, j] = geo[:, j] * s
    return out.astype(np.float32)


def jitter_scale(geo: np.ndarray, config, rng: np.random.Generator, max_factor: float) -> np.ndarray:
    """The geometry inputs (N, G) of one view with every ``scale`` column times one factor drawn
    log-uniformly in [1 / max_factor, max_factor]; the other columns as they are. A zoom by z
    multiplies a scene point's detected scale by z while the detector's scale range stays the
    same, so across two views only scale ratios within a view carry information; a network
    trained with each view's scales under its own factor cannot rest its gain on absolute scale
    agreeing between the views (the zoom oracle of the model card's segment 9 put two thirds of
    the 2x zoom loss there). Inputs in the ``local`` frame hold scale ratios already: returned
    as they are."""
    if "scale" not in config.geometry:
        raise ValueError(f"preset {config.preset!r} has no scale column to jitter "
                         f"({', '.join(config.geometry)})")
    return _times_one_factor(geo, config, rng, max_factor, "scale", positions=False)


def jitter_zoom(geo: np.ndarray, config, rng: np.random.Generator, max_factor: float) -> np.ndarray:
    """The geometry inputs (N, G) of one view as a zoom of the keypoint frame about the image centre
    would give them: positions and ``scale`` columns times one factor drawn log-uniformly in
    [1 / max_factor, max_factor], orientations as they are. Beside :func:`jitter_scale`: with
    the scale input closed that way a network leans on the positions instead (the model card's
    segment 10), so this closes both. Inputs in the ``local`` frame are unchanged by a zoom:
    returned as they are."""
    return _times_one_factor(geo, config, rng, max_factor, "zoom", positions=True)


def _times_one_factor(geo: np.ndarray, config, rng: np.random.Generator, max_factor: float, what: str,
                      positions: bool) -> np.ndarray:
    """:func:`jitter_scale` (``positions`` False) and :func:`jitter_zoom` (True): a copy of ``geo``
    (N, G) with its ``scale`` column, and the positions if asked, times one log-uniform factor;
    no draw from ``rng`` for local-frame inputs, which are returned as they are."""
    if max_factor < 1.0:
        raise ValueError(f"the {what} jitter's max_factor must be >= 1, got {max_factor}")
    if config.geometry_frame == "local":
        return np.array(geo, np.float32, copy=True)
    f = float(np.exp(rng.uniform(-np.log(max_factor), np.log(max_factor))))
    return _scale_geometry(geo, config, f, positions)


def zoom_geometry(geo, config, factor: float):
    """Image-frame geometry inputs (..., G), numpy or torch, as a zoom by ``factor`` about the image
    centre gives them: positions (normalised about the centre) and ``scale`` columns times
    ``factor``, other columns as they are. Same kind out as in."""
    if config.geometry_frame != "image":
        raise ValueError(f"a zoom of the keypoint frame is defined for image-frame inputs, not "
                         f"{config.geometry_frame!r} ones (they do not move with a zoom)")
    return _scale_geometry(geo, config, factor, positions=True)


def _scale_geometry(geo, config, factor: float, positions: bool):
    """A float32 copy of ``geo`` (..., G), numpy or torch, with its ``scale`` column, and the
    positions if ``positions``, times ``factor``."""
    out = geo.clone().float() if isinstance(geo, torch.Tensor) else np.array(geo, np.float32, copy=True)
    if positions:
        out[..., :2] *= factor
    if "scale" in config.geometry:
        out[..., config.geometry.index("scale")] *= factor
    return out


def jittered_zorder(xy: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The Z-order permutation (N,) of keypoints ``xy`` (N, 2, pixels) after a random similarity
    of the pixel frame: rotation uniform over the circle, scale log-uniform in [1/2, 2], a shift
    of up to a pixel. It is an order another view of the same keypoints can have: Morton order
    follows the pixel grid, so a camera roll or zoom reorders the sequence, and even a shift of
    one pixel moves keypoints across cells of the grid."""
    xy = np.asarray(xy, dtype=np.float64)
    if len(xy) == 0:
        return np.zeros(0, np.int64)
    theta = rng.uniform(-np.pi, np.pi)
    s = float(np.exp(rng.uniform(-np.log(2.0), np.log(2.0))))
    c, si = np.cos(theta), np.sin(theta)
    moved = s * (xy - xy.mean(0)) @ np.array([[c, si], [-si, c]]) + rng.uniform(0.0, 1.0, 2)
    return zorder_permutation(moved - moved.min(0))


def reorder_rows(desc: np.ndarray, geo: np.ndarray, perm: np.ndarray,
                 order: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`prepare_inputs`' ``desc`` (N, D) and ``geo`` (N, G), whose rows are
    ``original[perm]``, with the rows ``original[order]`` instead (e.g. :func:`jittered_zorder`)."""
    rows = inverse_permutation(perm)[order]
    return desc[rows], geo[rows]
