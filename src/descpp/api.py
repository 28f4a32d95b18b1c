"""Public API: :func:`load_model` and :class:`Enhancer`."""
from __future__ import annotations

import warnings
from contextlib import nullcontext
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch

from .autotune import choose_dtype
from .binary import pack_bits, unpack_bits
from .config import ModelConfig
from .model import DescPP
from .model.compiled import compile_model
from .weights import CheckpointError, default_weights_path, load_state, read_weights, resolve_config
from .zorder import inverse_permutation, zorder_permutation

_RUNTIME_OPTIONS = {"scan_backend", "dropout"}


def load_model(preset: str, weights: str | Path | None = None, **overrides) -> DescPP:
    """Build the Desc++ network of ``preset`` and load ``weights``.

    Args:
        preset: ``orb``, ``sift``, ``superpoint`` or ``alike``.
        weights: None (random initialisation), ``"default"`` (the weights shipped for the preset),
            or a path to one of our ``.safetensors`` files or an authors' ``.pt`` state dict.
        overrides: config fields, e.g. ``block="aft"`` or ``scan_backend="torch"``.
    Returns the module in eval mode; its ``forward(descriptors, keypoints)`` takes network-ready
    (N, D) / (N, G) or batched (B, N, D) / (B, N, G) tensors in Z-order.
    """
    config, path = resolve_config(preset, weights, **overrides)
    state = None
    if path is not None:
        state, stored = read_weights(path)
        if stored is not None:
            config = _merge_stored(stored, preset, overrides, path)
    model = DescPP(config)
    if state is not None:
        load_state(model, state, str(path))
    return model.eval()


def _merge_stored(stored: ModelConfig, preset: str, overrides: dict, path) -> ModelConfig:
    if stored.preset != preset:
        raise CheckpointError(f"{path} holds weights for preset {stored.preset!r}, not {preset!r}")
    structural = {k: v for k, v in overrides.items() if k not in _RUNTIME_OPTIONS}
    clash = {k: (getattr(stored, k), v) for k, v in structural.items() if getattr(stored, k) != v}
    if clash:
        raise CheckpointError(f"{path} was trained with {clash} (stored, requested)")
    runtime = {k: v for k, v in overrides.items() if k in _RUNTIME_OPTIONS}
    return stored.replace(**runtime) if runtime else stored


def normalize_keypoints(xy: np.ndarray, image_size) -> np.ndarray:
    """SuperGlue-style ``(p - c) / (0.7 * max(W, H))`` with ``c = (W/2, H/2)``, in float32."""
    w, h = float(image_size[0]), float(image_size[1])
    xy = np.asarray(xy, dtype=np.float32)
    return (xy - np.array([w / 2, h / 2], np.float32)) / np.float32(0.7 * max(w, h))


class Enhancer:
    """Enhance one image's raw extractor output; the descriptors keep their format.

    ``enhance`` takes a dict with
      - ``keypoints`` (N, 2) pixel coordinates, OpenCV convention (top-left pixel centre at (0, 0));
      - ``descriptors`` (N, 32) uint8 packed bits for ``orb``, (N, D) float otherwise;
      - ``image_size`` (W, H);
      - ``scales`` (N,) and ``oris`` (N,) radians for ``orb``/``sift`` (ORB: ``cv2.KeyPoint.size / 31``;
        SIFT: pycolmap's scale), or ``keypoint_scores`` (N,) for ``superpoint``/``alike``;
    numpy arrays or torch tensors, and returns a copy with ``descriptors`` replaced (same kind,
    dtype and order as given; ``descriptors_raw`` keeps the input).

    Args:
        preset: network preset.
        weights: see :func:`load_model`; ``"default"`` uses the shipped weights (a warning and random
            initialisation when this version ships none).
        device: torch device; default CUDA when available, else CPU.
        dtype: ``"fp32"``, ``"bf16"`` (bf16 matmuls; the scan, LayerNorms and softmaxes stay fp32)
            or ``"auto"``: fp32, except on CPUs with native bf16 matmuls (AMX / AVX512-BF16) where
            bf16 measures faster for this network (timed once, cached; see :mod:`descpp.autotune`).
        compile: run the network through ``torch.compile`` (see :mod:`descpp.model.compiled`):
            the first image pays about a minute of compilation, later ones run faster; images of
            fewer than 2 keypoints stay eager (a size-1 graph would compile again).
    """

    def __init__(self, preset: str = "orb", weights: str | Path | None = "default",
                 device: str | torch.device | None = None, dtype: str = "auto", compile: bool = False,
                 **overrides):
        if str(weights) == "default" and default_weights_path(preset) is None:
            warnings.warn(f"no shipped weights for {preset!r}: the Enhancer is UNTRAINED", stacklevel=2)
            weights = None
        self.trained = weights is not None
        self.device = torch.device(device) if device is not None else torch.device(
            "cuda" if torch.cuda.is_available() else "cpu")
        if dtype not in ("fp32", "bf16", "auto"):
            raise ValueError(f"dtype must be 'fp32', 'bf16' or 'auto', got {dtype!r}")
        self.model = load_model(preset, weights, **overrides).to(self.device)
        self.config = self.model.config
        self.dtype = choose_dtype(self.model, self.device) if dtype == "auto" else dtype
        self.forward = compile_model(self.model, self.device) if compile else self.model

    @classmethod
    def from_model(cls, model: DescPP, device=None, dtype: str = "fp32") -> "Enhancer":
        """Wrap an existing network (e.g. the one being trained) without loading weights."""
        self = cls.__new__(cls)
        self.model, self.config, self.trained = model, model.config, True
        self.device = torch.device(device) if device is not None else next(model.parameters()).device
        self.dtype = choose_dtype(model, self.device) if dtype == "auto" else dtype
        self.forward = model
        return self

    def prepare(self, features: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Network inputs in Z-order and the permutation; see :func:`prepare_inputs`."""
        return prepare_inputs(self.config, features)

    # -- inference ------------------------------------------------------------------------------
    @torch.inference_mode()
    def run(self, desc: np.ndarray, geo: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """The network on prepared inputs: (N, D), (N, G) -> (N, D) float32 (Z-order kept), or
        padded batches (B, N, D), (B, N, G) with a (B, N) ``mask`` of real rows."""
        if desc.shape[-2] == 0:
            return np.zeros((*desc.shape[:-1], self.config.descriptor_dim), np.float32)
        d = torch.from_numpy(np.ascontiguousarray(desc)).to(self.device)
        k = torch.from_numpy(np.ascontiguousarray(geo)).to(self.device)
        m = None if mask is None else torch.from_numpy(mask).to(self.device)
        ctx = torch.autocast(self.device.type, dtype=torch.bfloat16) if self.dtype == "bf16" \
            else nullcontext()
        forward = self.forward if desc.shape[-2] >= 2 else self.model
        with ctx:
            out = forward(d, k, m)
        return out.float().cpu().numpy()

    def enhance(self, features: Mapping[str, Any]) -> dict[str, Any]:
        """Enhanced copy of ``features``; see the class docstring."""
        desc, geo, perm = self.prepare(features)
        return self._finish(features, self.run(desc, geo), perm)

    def enhance_many(self, features_list: list[Mapping[str, Any]], batch: bool | None = None) -> list[dict[str, Any]]:
        """:meth:`enhance` of several images (e.g. the two views of a stereo frame) in one forward.

        On CUDA (or with ``batch=True``) the images are padded at the end to the largest N and
        masked (AFT/attention ignore the padding; the causal Mamba scan never sees it), so each
        result equals its own :meth:`enhance` up to float rounding. On CPU one call per image is
        as fast (two ORB images of ~1000 keypoints, Sapphire Rapids, descpp 0.2: 2 threads fp32
        75-81 ms as two calls vs 75-77 ms batched, bf16 49-51 vs 44-59 ms over three runs; 1 thread
        fp32 133 vs 139 ms, bf16 78 vs 88 ms), so ``batch=None`` batches on CUDA only.
        """
        if batch is None:
            batch = self.device.type == "cuda"
        prepared = [self.prepare(f) for f in features_list]
        n_max = max((len(d) for d, _, _ in prepared), default=0)
        if not batch or len(prepared) < 2 or n_max == 0:
            return [self._finish(f, self.run(d, k), p) for f, (d, k, p) in zip(features_list, prepared)]
        b, dim, g = len(prepared), self.config.descriptor_dim, prepared[0][1].shape[1]
        desc, geo = np.zeros((b, n_max, dim), np.float32), np.zeros((b, n_max, g), np.float32)
        mask = np.zeros((b, n_max), bool)
        for i, (d, k, _) in enumerate(prepared):
            desc[i, :len(d)], geo[i, :len(d)], mask[i, :len(d)] = d, k, True
        out = self.run(desc, geo, mask)
        return [self._finish(f, out[i, :len(p[0])], p[2]) for i, (f, p) in enumerate(zip(features_list, prepared))]

    def _finish(self, features: Mapping[str, Any], out: np.ndarray, perm: np.ndarray) -> dict[str, Any]:
        """Undo the Z-order of the network output (N, D) and restore the caller's format."""
        out = out[inverse_permutation(perm)]
        raw = features["descriptors"]
        if self.config.binary:
            enhanced = pack_bits(out)
        else:
            enhanced = out.astype(_as_numpy(raw, "descriptors").dtype, copy=False)
        result = dict(features)
        result["descriptors_raw"] = raw
        result["descriptors"] = torch.from_numpy(enhanced).to(raw.device) \
            if isinstance(raw, torch.Tensor) else enhanced
        return result

    __call__ = enhance


def prepare_inputs(config: ModelConfig, features: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validate raw features and make the network inputs.

    Returns ``desc`` (N, D) float32 (±1 for binary presets), ``geo`` (N, G) float32 normalised
    geometry, both in Z-order, and ``perm`` (N,) int64 with ``sorted = original[perm]``.
    """
    for key in ("keypoints", "descriptors", "image_size"):
        if key not in features:
            raise ValueError(f"features[{key!r}] is missing")
    xy = _as_numpy(features["keypoints"], "keypoints").astype(np.float32)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"keypoints must be (N, 2), got shape {xy.shape}")
    n = xy.shape[0]
    size = np.asarray(_as_numpy(features["image_size"], "image_size"), dtype=np.float64).reshape(-1)
    if size.shape != (2,) or not (size > 0).all():
        raise ValueError(f"image_size must be (W, H) > 0, got {size.tolist()}")
    desc = _network_descriptors(config, _as_numpy(features["descriptors"], "descriptors"), n)
    xy = xy + np.float32(config.pixel_offset)
    geo = np.concatenate([normalize_keypoints(xy, size).reshape(n, 2),
                          *(c[:, None] for c in _geometry_columns(config, features, n))], axis=1)
    perm = zorder_permutation(xy)
    return desc[perm], geo[perm], perm


_COLUMN_KEYS = {"scale": "scales", "orientation": "oris", "score": "keypoint_scores"}


def _geometry_columns(config: ModelConfig, features: Mapping[str, Any], n: int) -> list[np.ndarray]:
    cols = []
    for col in config.geometry[2:]:
        key = _COLUMN_KEYS[col]
        if key not in features:
            raise ValueError(f"preset {config.preset!r} needs features[{key!r}] ({col})")
        v = _as_numpy(features[key], key).astype(np.float32).reshape(-1)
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


def _as_numpy(x: Any, name: str) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    arr = np.asarray(x)
    if arr.dtype == object:
        raise TypeError(f"features[{name!r}] is not a numeric array")
    if np.issubdtype(arr.dtype, np.floating) and not np.isfinite(arr).all():
        raise ValueError(f"features[{name!r}] contains NaN or inf")
    return arr
