"""Public API: :func:`load_model` and :class:`Enhancer`."""
from __future__ import annotations

import warnings
from contextlib import nullcontext
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch

from .autotune import choose_dtype
from .binary import pack_bits
from .config import ModelConfig
from .heap import retain_freed_memory
from .inputs import as_numpy, prepare_inputs
from .model import DescPP
from .model.compiled import compile_model
from .model.quantized import quantize_int8
from .roll_ensemble import with_roll_ensemble
from .weights import CheckpointError, default_weights_path, load_state, read_weights, resolve_config
from .zorder import inverse_permutation

_RUNTIME_OPTIONS = {"scan_backend", "dropout", "roll_ensemble"}


def load_model(preset: str, weights: str | Path | None = None, **overrides) -> DescPP:
    """Build the Desc++ network of ``preset`` and load ``weights``.

    Args:
        preset: ``orb``, ``sift``, ``superpoint`` or ``alike``.
        weights: None (untrained: the network starts as the identity, raw descriptors out), ``"default"`` (the weights shipped for the preset),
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
        dtype: ``"fp32"``, ``"bf16"`` (bf16 matmuls; the scan, LayerNorms and softmaxes stay fp32),
            ``"int8"`` (CPU: dynamically quantised int8 linear layers, :mod:`descpp.model.quantized`)
            or ``"auto"``: the fastest of those this CPU runs well (bf16 only with native bf16
            matmuls, int8 only where it agrees with fp32 on these weights), timed once and cached
            (:mod:`descpp.autotune`); fp32 on CUDA.
        compile: run the network through ``torch.compile`` (see :mod:`descpp.model.compiled`):
            the first image pays about a minute of compilation, later ones run faster; images of
            fewer than 2 keypoints stay eager (a size-1 graph would compile again). Not with int8
            (``auto`` then chooses between fp32 and bf16).
        retain_memory: on CPU, keep freed memory in the process heap (glibc's mmap and trim
            thresholds raised, process-wide: :mod:`descpp.heap`), so large keypoint counts do not
            fault in fresh pages every call; the process then keeps its peak heap.
        roll_ensemble: K >= 1, or None for what the weights were trained with (1 for all but
            weights trained with ``--roll-ensemble``). With K > 1 the output is the mean of the
            network over K rolls of the keypoint frame (:class:`~descpp.roll_ensemble.RollEnsemble`): a
            camera roll by a multiple of 360/K degrees permutes the K terms, so the result does not
            depend on it; K times the network's cost. Image-frame weights only.
    """

    def __init__(self, preset: str = "orb", weights: str | Path | None = "default",
                 device: str | torch.device | None = None, dtype: str = "auto", compile: bool = False,
                 retain_memory: bool = True, roll_ensemble: int | None = None, **overrides):
        if str(weights) == "default" and default_weights_path(preset) is None:
            warnings.warn(f"no shipped weights for {preset!r}: the Enhancer is untrained and returns the raw descriptors", stacklevel=2)
            weights = None
        self.trained = weights is not None
        self.device = torch.device(device) if device is not None else torch.device(
            "cuda" if torch.cuda.is_available() else "cpu")
        if dtype not in ("fp32", "bf16", "int8", "auto"):
            raise ValueError(f"dtype must be 'fp32', 'bf16', 'int8' or 'auto', got {dtype!r}")
        if dtype == "int8" and (self.device.type != "cpu" or compile):
            raise ValueError("dtype='int8' runs on CPU and without compile=True; "
                             f"got device {self.device.type}, compile={compile}")
        if retain_memory and self.device.type == "cpu":
            retain_freed_memory()  # before choose_dtype times the candidates
        if roll_ensemble is not None:
            overrides["roll_ensemble"] = roll_ensemble
        self.model = load_model(preset, weights, **overrides).to(self.device)
        self.config = self.model.config
        self._select_network(dtype, compile)

    def _select_network(self, dtype: str, compile: bool = False):
        """Set ``dtype`` (resolving ``auto``), ``forward`` (what runs N >= 2) and ``eager`` (N < 2)."""
        quantized = None
        if dtype == "auto":
            dtype, quantized = choose_dtype(self.model, self.device, allow_int8=not compile)
        elif dtype == "int8":
            quantized = quantize_int8(self.model)
        self.dtype = dtype
        self.eager = with_roll_ensemble(quantized if quantized is not None else self.model, self.config)
        self.forward = with_roll_ensemble(compile_model(self.model, self.device), self.config) if compile \
            else self.eager

    @classmethod
    def from_model(cls, model: DescPP, device=None, dtype: str = "fp32") -> "Enhancer":
        """Wrap an existing network (e.g. the one being trained) without loading weights; it runs
        with its config's ``roll_ensemble``."""
        self = cls.__new__(cls)
        self.model, self.config, self.trained = model, model.config, True
        self.device = torch.device(device) if device is not None else next(model.parameters()).device
        self._select_network(dtype)  # int8: a quantised copy of the weights as they are now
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
        forward = self.forward if desc.shape[-2] >= 2 else self.eager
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
        result equals its own :meth:`enhance` up to float rounding. On CPU one call per image
        measured as fast as the padded batch (docs/runtime.md), so ``batch=None`` batches on CUDA
        only.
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
            enhanced = out.astype(as_numpy(raw, "descriptors").dtype, copy=False)
        result = dict(features)
        result["descriptors_raw"] = raw
        result["descriptors"] = torch.from_numpy(enhanced).to(raw.device) \
            if isinstance(raw, torch.Tensor) else enhanced
        return result

    __call__ = enhance
