"""Method names of the evaluations: ``orb``, ``sift-opencv``, ``orb+descpp``, ``orb+descpp:W.safetensors``."""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

from .features import get_extractor
from .preset_map import EXTRACTOR_PRESET


@dataclass
class Method:
    """An extractor, optionally followed by a Desc++ enhancer."""

    name: str
    extractor_name: str
    weights: str | None = None      # None: raw; "default" or a path
    enhancer: object | None = None  # an already built Enhancer (e.g. the model being trained)
    n_features: int | None = None
    options: dict = field(default_factory=dict)  # extra extractor options (precomputed features)
    dtype: str = "auto"             # the Enhancer's dtype (fp32, bf16, int8, auto)
    roll_ensemble: int | None = None  # the Enhancer's roll_ensemble (None: the weights' own)

    @property
    def enhanced(self) -> bool:
        return self.weights is not None or self.enhancer is not None

    @property
    def preset(self) -> str:
        return EXTRACTOR_PRESET[self.extractor_name]

    def cache_key(self) -> str | None:
        """Folder name for cached features; None when the features must not be cached."""
        if self.enhancer is not None:
            return None
        key = self.raw_cache_key()
        if key is None or self.weights is None:
            return key
        path = self.weights
        if path == "default":
            from .weights import default_weights_path

            path = default_weights_path(self.preset)
            if path is None:
                return None
        elif (name := _registry_name(path, self.preset)) is not None:
            from .hub import cached_path, get_entry

            path = cached_path(get_entry(name))
        digest = hashlib.sha1(Path(path).read_bytes()).hexdigest()[:12]
        return (f"{key}+descpp-{digest}" + ("" if self.dtype == "auto" else f"-{self.dtype}")
                + ("" if self.roll_ensemble is None else f"-roll{self.roll_ensemble}"))

    def raw_cache_key(self) -> str | None:
        """Folder name for the extractor's own (not enhanced) features; None for precomputed ones."""
        if self.options:
            return None  # precomputed features are read, not cached
        return f"{self.extractor_name}-n{self.n_features}"

    def build(self, device=None):
        """``(extractor, enhancer or None)``."""
        opts = {} if self.n_features is None else (
            {"n_features": self.n_features} if self.preset == "orb" else {"max_features": self.n_features})
        extractor = get_extractor(self.extractor_name, **opts, **self.options)
        enhancer = self.enhancer
        if enhancer is None and self.weights is not None:
            from .api import Enhancer

            enhancer = Enhancer(self.preset, weights=self.weights, device=device, dtype=self.dtype,
                                roll_ensemble=self.roll_ensemble)
        return extractor, enhancer


def _registry_name(weights: str, preset: str) -> str | None:
    """``authors`` -> ``authors-<preset>``; a name of ``descpp weights list`` as is; else None."""
    from .hub import REGISTRY

    name = f"authors-{preset}" if weights == "authors" else weights
    return name if name in REGISTRY else None


def parse_method(spec: str, n_features: int | None = None, dtype: str = "auto",
                 roll_ensemble: int | None = None) -> Method:
    """Parse ``<extractor>[+descpp[:<weights>]]``; weights: a file, ``authors`` or a registry name;
    ``dtype`` and ``roll_ensemble``: what an enhanced method's Enhancer runs with (with K > 1 the
    method's name gains `` (roll x K)``, so the tables say it; None: the weights' own)."""
    base, plus, rest = spec.partition("+")
    if base not in EXTRACTOR_PRESET:
        raise ValueError(f"unknown extractor {base!r} in method {spec!r}; "
                         f"choose from {sorted(EXTRACTOR_PRESET)}")
    if not plus:
        return Method(spec, base, None, n_features=n_features)
    head, colon, weights = rest.partition(":")
    if head != "descpp":
        raise ValueError(f"method {spec!r}: expected '<extractor>+descpp[:<weights>]'")
    if colon and not weights:
        raise ValueError(f"method {spec!r}: empty weights path after ':'")
    if colon and not Path(weights).is_file() and not _registry_name(weights, EXTRACTOR_PRESET[base]):
        raise FileNotFoundError(f"method {spec!r}: weights file not found: {weights}")
    name = spec if roll_ensemble is None else f"{spec} (roll x {roll_ensemble})"
    return Method(name, base, weights if colon else "default", n_features=n_features, dtype=dtype,
                  roll_ensemble=roll_ensemble)
