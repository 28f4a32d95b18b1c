"""Model configuration and the paper's presets (SPEC sections 2 and 4)."""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass

BLOCKS = ("mamba-afts", "aft", "transformer", "mamba")
GEOMETRY_FRAMES = ("image", "local")


@dataclass(frozen=True)
class ModelConfig:
    """Everything that fixes the network's shape, stored beside our weights.

    ``geometry`` names the keypoint columns the network reads, in order; ``lff_groups`` splits them
    into Fourier-feature groups. ``binary`` presets output tanh values binarised by sign; float
    presets output unit vectors. ``pixel_offset`` is added to OpenCV-convention keypoints before
    normalisation: the coordinate convention the weights were trained with (0.5 for pycolmap/COLMAP,
    whose top-left pixel centre is (0.5, 0.5)). ``blind_geometry`` names geometry columns the
    network is fed as zeros, whatever the extractor says: a network that cannot see positions and
    orientations is unchanged by a camera roll except through the rows' Z-order. ``geometry_frame``
    says in which frame the geometry columns are given: ``"image"`` (the paper's: positions in the
    image, the extractor's scale and orientation) or ``"local"`` (each keypoint's neighbourhood in
    its own frame, :func:`descpp.inputs.local_frame_geometry`: unchanged by a roll, zoom or shift
    of the image); the checkpoint keys are the same for both. ``roll_ensemble`` K > 1 says the
    weights are run as the mean of the network over K rolls of the keypoint frame
    (:class:`descpp.roll_ensemble.RollEnsemble`), as they were trained; image-frame only.
    ``context_radius`` > 0 makes every AFT branch pool over a Gaussian neighbourhood of each
    keypoint instead of over all N (:func:`descpp.model.context.gaussian_neighbourhood`): its width
    is ``context_radius`` times the keypoint's scale column (1 for presets without one), in the
    normalised frame of the x, y columns (1 = 0.7 x the longer image side). A zoom multiplies the
    positions and the scales alike, so the neighbourhood covers the same part of the scene, where
    the paper's global pooling (0, the default) sees a zoomed view's context shrink. The checkpoint
    keys are the same; image-frame only; O(N^2) instead of O(N).
    """

    preset: str
    descriptor_dim: int
    binary: bool
    geometry: tuple[str, ...]
    lff_groups: tuple[int, ...]
    lff_dims: tuple[int, ...]
    lff_gammas: tuple[float, ...]
    denc_layers: tuple[int, ...]
    kenc_layers: tuple[int, ...]
    num_layers: int = 2
    block: str = "mamba-afts"
    d_state: int = 16
    d_conv: int = 3
    expand: int = 2
    num_heads: int = 4
    dropout: float = 0.1
    pixel_offset: float = 0.0
    scan_backend: str = "auto"
    blind_geometry: tuple[str, ...] = ()
    geometry_frame: str = "image"
    roll_ensemble: int = 1
    context_radius: float = 0.0

    def __post_init__(self):
        if self.block not in BLOCKS:
            raise ValueError(f"unknown context block {self.block!r}; choose from {BLOCKS}")
        if sum(self.lff_groups) != len(self.geometry):
            raise ValueError("lff_groups must cover the geometry columns exactly")
        unknown = set(self.blind_geometry) - set(self.geometry)
        if unknown:
            raise ValueError(f"blind_geometry names {sorted(unknown)}, not geometry columns of {self.preset!r} "
                             f"({', '.join(self.geometry)})")
        if self.geometry_frame not in GEOMETRY_FRAMES:
            raise ValueError(f"unknown geometry_frame {self.geometry_frame!r}; choose from {GEOMETRY_FRAMES}")
        if self.geometry_frame == "local" and tuple(self.geometry) != ("x", "y", "scale", "orientation"):
            raise ValueError(f"geometry_frame 'local' needs the columns x, y, scale, orientation; preset "
                             f"{self.preset!r} has {', '.join(self.geometry)}")
        if isinstance(self.roll_ensemble, bool) or not isinstance(self.roll_ensemble, int) or self.roll_ensemble < 1:
            raise ValueError(f"roll_ensemble must be an integer >= 1, got {self.roll_ensemble!r}")
        if self.roll_ensemble > 1 and self.geometry_frame != "image":
            raise ValueError(f"roll_ensemble needs image-frame inputs; geometry_frame {self.geometry_frame!r} "
                             "does not move with a roll")
        if isinstance(self.context_radius, bool) or not isinstance(self.context_radius, (int, float)) \
                or not 0.0 <= self.context_radius < float("inf"):
            raise ValueError(f"context_radius must be a finite number >= 0, got {self.context_radius!r}")
        if self.context_radius > 0 and self.geometry_frame != "image":
            raise ValueError(f"context_radius needs image-frame positions; geometry_frame {self.geometry_frame!r} "
                             "has none")
        if self.context_radius > 0 and self.block not in ("mamba-afts", "aft"):
            raise ValueError(f"context_radius makes the AFT pooling local; block {self.block!r} has no AFT")
        if not (len(self.lff_groups) == len(self.lff_dims) == len(self.lff_gammas)):
            raise ValueError("lff_groups, lff_dims and lff_gammas must have one entry per group")
        if any(d % 2 for d in self.lff_dims):
            raise ValueError("lff_dims must be even (cos and sin halves)")
        if not 0.0 <= float(self.dropout) < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")

    @property
    def dt_rank(self) -> int:
        return -(-self.descriptor_dim // 16)

    @property
    def descriptor_bytes(self) -> int:
        return self.descriptor_dim // 8

    def replace(self, **overrides) -> "ModelConfig":
        unknown = set(overrides) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise TypeError(f"unknown model option(s): {sorted(unknown)}")
        if "block" in overrides and "num_layers" not in overrides:
            overrides["num_layers"] = block_layers(self, overrides["block"])
        return dataclasses.replace(self, **{k: tuple(v) if isinstance(v, list) else v
                                            for k, v in overrides.items()})

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> "ModelConfig":
        data = json.loads(text)
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - names
        if unknown:
            raise ValueError(f"checkpoint config has unknown fields {sorted(unknown)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})


_XY_SCALE_ORI = dict(geometry=("x", "y", "scale", "orientation"), lff_groups=(2, 1, 1),
                     lff_dims=(64, 32, 32), lff_gammas=(20.0, 5.0, 1.0))
_XY_SCORE = dict(geometry=("x", "y", "score"), lff_groups=(2, 1), lff_dims=(64, 64),
                 lff_gammas=(20.0, 5.0))

PRESETS: dict[str, ModelConfig] = {
    "orb": ModelConfig("orb", 256, True, denc_layers=(512, 256), kenc_layers=(128, 256),
                       **_XY_SCALE_ORI),
    "sift": ModelConfig("sift", 128, False, denc_layers=(256, 128), kenc_layers=(128, 128),
                        pixel_offset=0.5, **_XY_SCALE_ORI),
    "superpoint": ModelConfig("superpoint", 256, False, denc_layers=(512, 256),
                              kenc_layers=(128, 256), **_XY_SCORE),
    "alike": ModelConfig("alike", 128, False, denc_layers=(256, 128), kenc_layers=(128, 128),
                         num_layers=6, **_XY_SCORE),
}

# Layers per context block so that every ablation variant stays within 10 % of the preset's
# parameter budget: an AFT or attention layer (with its FFN) holds ~55 % of a Mamba-AFTs layer,
# a Mamba-only layer ~73 %.
_LAYER_FACTOR = {"mamba-afts": 1.0, "aft": 2.0, "transformer": 2.0, "mamba": 1.5}


def block_layers(config: ModelConfig, block: str) -> int:
    """Number of layers of ``block`` that matches the preset's Mamba-AFTs budget."""
    if block not in BLOCKS:
        raise ValueError(f"unknown context block {block!r}; choose from {BLOCKS}")
    base = PRESETS[config.preset].num_layers if config.preset in PRESETS else config.num_layers
    return max(1, round(base * _LAYER_FACTOR[block]))


def get_config(preset: str, **overrides) -> ModelConfig:
    """The preset's configuration with ``overrides`` applied (e.g. ``block="aft"``)."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose from {sorted(PRESETS)}")
    return PRESETS[preset].replace(**overrides) if overrides else PRESETS[preset]
