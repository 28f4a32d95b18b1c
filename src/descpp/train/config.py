"""Training configuration: the authors' defaults, overridable from YAML and flags."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path


def _option(default, help: str):
    """A training option: its default and the one-line help ``descpp train --help`` shows."""
    return dataclasses.field(default=default, metadata={"help": help})


UNMATCHED_TERMS = ("margin", "excess", "mutual")


@dataclass
class TrainConfig:
    preset: str = _option("orb", "network preset: orb or sift")
    data: str = _option("", '"homography:DIR" (pairs warped from the images in DIR; several folders as '
                            '"homography:A,B@0.5", B drawn with weight 0.5 against 1) or "megadepth:ROOT"')
    mix_data: str | None = _option(None, '"KIND:WHERE@SHARE": that share of the pairs from a second source, '
                                         'e.g. "megadepth:ROOT@0.25" (depth pairs beside --data\'s)')
    out: str = _option("runs/train", "output folder (weights, checkpoint, metrics.jsonl)")
    val: str | None = _option(None, "folder of held-out photos: validation RG@5 every epoch")
    block: str = _option("mamba-afts", "context block: mamba-afts (the paper's), aft, transformer or mamba")
    init: str | None = _option(None, 'start from these weights (a .safetensors, an authors\' .pt, "default", '
                                     'a registry name) instead of the identity; --resume takes precedence')
    dropout: float | None = _option(None, "dropout (default: the preset's, 0.1 as the authors')")
    lr: float = _option(1e-3, "peak learning rate (AdamW)")
    weight_decay: float = _option(0.01, "AdamW weight decay")
    grad_clip: float | None = _option(None, "clip the global gradient norm to this (default: no clipping)")
    warmup_steps: int = _option(500, "linear warm-up steps before the cosine decay")
    min_lr_ratio: float = _option(0.01, "the cosine decays to this fraction of --lr")
    batch_size: int = _option(16, "pairs per optimiser step (over all processes)")
    epochs: int = _option(50, "epochs of the schedule")
    pairs_per_epoch: int = _option(800, "homography pairs per epoch (MegaDepth: 300 per scene)")
    max_steps: int | None = _option(None, "stop early at this step (the schedule still spans all epochs)")
    seed: int = _option(42, "seed of the pairs, their order and every jitter")
    crop: int = _option(512, "side of the square training views, pixels")
    max_keypoints: int = _option(2048, "keypoints per view, at most")
    boost_weight: float = _option(1.0, "weight of the booster term (the paper: 1)")
    loss_bins: int = _option(10, "FastAP histogram bins over [0, max distance] (the paper: 10)")
    binary_loss: str = _option("ste", 'ORB: "ste" (sign forward, tanh gradient; the authors\') or "tanh" '
                                      '(the loss on the tanh values)')
    nce_weight: float = _option(0.0, "weight of the softmax term over the other view (0: the paper's loss)")
    nce_temperature: float = _option(0.05, "temperature of the softmax terms")
    unmatched_weight: float = _option(0.0, "weight of the term for keypoints without a correspondence")
    unmatched_margin: float = _option(0.3, "similarity (a.b / D for ORB, cosine for float) unmatched "
                                           "keypoints must stay below")
    unmatched_term: str = _option("margin", "the term for keypoints without a correspondence: margin (their "
                                            "similarity to the other view below --unmatched-margin), excess (their "
                                            "soft maximum similarity to it no higher than raw's) or mutual (their "
                                            "soft chance of a mutual nearest-neighbour match no higher than raw's)")
    roll_weight: float = _option(0.0, "weight of the term on how far the output moves when the keypoint frame "
                                      "rolls (one view's geometry inputs under a random roll about the image "
                                      "centre, one more forward pass; summed over keypoints, 0: off)")
    roll_zoom: float = _option(1.0, "the roll term's frame also zooms about the image centre by one factor drawn "
                                    "log-uniformly in [1/Z, Z] (positions and scale inputs times it: the "
                                    "output held under a roll and a zoom together; 1: roll only)")
    bf16: bool | str = _option("auto", 'bf16 autocast: true, false or "auto" (on CUDA, and on CPUs that '
                                       'multiply bf16 natively: AMX / AVX512-BF16; elsewhere it is emulated, slower)')
    resample: bool = _option(False, "new random views every epoch (re-extracts features)")
    motion_blur: bool = _option(False, "homography data: random motion blur in the photometric change")
    identity_fraction: float = _option(0.0, "homography data: share of pairs with photometric change only")
    warp: str = _option("corners", 'homography data: "corners" (roll ±30°, zoom 0.7-1.4, corner shifts) or '
                                   '"orbit" (a camera orbiting the plane, the three ranges below)')
    max_rotation_deg: float = _option(180.0, "orbit: in-plane roll drawn uniformly in ±this")
    max_zoom: float = _option(2.0, "orbit: zoom drawn log-uniformly in [1/this, this]")
    max_tilt_deg: float = _option(70.0, "orbit: out-of-plane tilt drawn in [0, this]")
    orbit_fraction: float | None = _option(None, "homography data: share of the warped pairs drawn by the "
                                                 "orbit, the rest by the corners (default: all by --warp)")
    zoom_fraction: float = _option(0.0, "homography data: share of the warped pairs drawn as strong zooms "
                                        "(1.41-2x in or out for max_zoom 2, any roll, tilt to 15°)")
    clean_reference: bool = _option(False, "homography data: photometric change on view B only")
    geometry_jitter: bool = _option(False, "each view's geometry inputs under a random similarity (rotation, "
                                           "scale, shift) of the keypoint frame: inputs.jitter_geometry")
    scale_jitter: float = _option(1.0, "each view's scale inputs times its own factor, log-uniform in "
                                       "[1/this, this] (1: off): inputs.jitter_scale")
    zoom_jitter: float = _option(1.0, "each view's positions and scale inputs times its own factor, "
                                      "log-uniform in [1/this, this], as a zoom of the keypoint frame "
                                      "(1: off): inputs.jitter_zoom")
    shared_roll: bool = _option(False, "both views' geometry inputs under one random roll of the keypoint "
                                       "frame (the pair as a rolled camera sees it)")
    roll_ensemble: int | None = _option(None, "train (and validate) the mean of the network over K rolls of "
                                              "the keypoint frame, stored with the weights (default: the init's)")
    blind_geometry: str | None = _option(None, 'comma-separated geometry columns the network is fed as zeros, '
                                               'e.g. "x,y,orientation"')
    geometry_frame: str | None = _option(None, '"image" or "local" (each keypoint\'s neighbourhood in its own '
                                               'frame; default: the init\'s)')
    context_radius: float | None = _option(None, "AFT pooling over a Gaussian neighbourhood of each keypoint, "
                                                 "this times its scale column wide in the normalised frame "
                                                 "(0: the paper's global pooling; default: the init's)")
    order_jitter: bool = _option(False, "each view's rows in the Z-order of a randomly moved pixel frame "
                                        "(roll, zoom, shift), as real views order them")
    snapshot_every: int | None = _option(None, "also keep OUT/snapshots/step_XXXXXX.safetensors every this "
                                               "many steps")
    cache: str | None = _option(None, "feature pool folder (default OUT/cache); runs may share one")
    checkpoint_every: int = _option(25, "write OUT/checkpoint.safetensors (for --resume) every this many steps")
    val_sequences: int | None = _option(None, "validation sequences (default: all), half illumination, "
                                              "half viewpoint")
    val_warp: str = _option("orbit", 'viewpoint validation sequences: "orbit" (strong perspective) or "corners"')
    val_invariance: bool = _option(True, "validate on the invariance table too (descpp eval invariance)")
    val_invariance_images: str | None = _option(None, "a second folder whose invariance table also gates "
                                                      "(held-out textures: photographs under-state the roll rows "
                                                      "of textured scenes)")
    tensorboard: bool = _option(False, "also log to TensorBoard (OUT/tb)")
    threads: int | None = _option(None, "torch threads (default: torch's)")
    megadepth_allow_pickle: bool = _option(False, "unpickle the published MegaDepth scene_info files "
                                                  "(they need it; trust the source)")

    def __post_init__(self):
        if self.grad_clip is not None and float(self.grad_clip) <= 0:
            raise ValueError(f"grad_clip must be > 0 (or unset), got {self.grad_clip}")
        if int(self.loss_bins) < 1:
            raise ValueError(f"loss_bins must be >= 1, got {self.loss_bins}")
        if self.binary_loss not in ("ste", "tanh"):
            raise ValueError(f"binary_loss must be 'ste' or 'tanh', got {self.binary_loss!r}")
        if self.unmatched_term not in UNMATCHED_TERMS:
            raise ValueError(f"unmatched_term must be one of {', '.join(UNMATCHED_TERMS)}; got {self.unmatched_term!r}")
        if float(self.nce_temperature) <= 0:
            raise ValueError(f"nce_temperature must be > 0, got {self.nce_temperature}")
        if self.bf16 not in (True, False, "auto"):
            raise ValueError(f"bf16 must be true, false or 'auto', got {self.bf16!r}")
        if not 0.0 <= float(self.identity_fraction) <= 1.0:
            raise ValueError(f"identity_fraction must be in [0, 1], got {self.identity_fraction}")
        if not float(self.scale_jitter) >= 1.0:
            raise ValueError(f"scale_jitter must be >= 1 (1: off), got {self.scale_jitter}")
        if not float(self.zoom_jitter) >= 1.0:
            raise ValueError(f"zoom_jitter must be >= 1 (1: off), got {self.zoom_jitter}")
        if not float(self.roll_zoom) >= 1.0:
            raise ValueError(f"roll_zoom must be >= 1 (1: roll only), got {self.roll_zoom}")
        if float(self.roll_zoom) > 1.0 and not self.roll_weight:
            raise ValueError("roll_zoom zooms the roll term's frame: it needs roll_weight > 0")
        if self.mix_data is not None:
            self.mix_source()

    def mix_source(self) -> tuple[str, float]:
        """``mix_data`` split into the source (``KIND:WHERE``) and its share of the pairs."""
        source, at, share = str(self.mix_data).rpartition("@")
        try:
            value = float(share) if at and ":" in source else None
        except ValueError:
            value = None
        if value is None or not 0.0 < value < 1.0:
            raise ValueError(f"mix_data must be KIND:WHERE@SHARE with SHARE in (0, 1), e.g. "
                             f"megadepth:runs/depth@0.25; got {self.mix_data!r}")
        return source, value

    def autocast_bf16(self, device) -> bool:
        """Whether training steps on ``device`` (a torch.device) run under bf16 autocast."""
        if self.bf16 != "auto":
            return bool(self.bf16)
        if device.type == "cuda":
            return True
        from ..autotune import native_bf16

        return device.type == "cpu" and native_bf16()

    @classmethod
    def from_yaml(cls, path: str | Path, **overrides) -> "TrainConfig":
        import yaml

        data = yaml.safe_load(Path(path).read_text()) or {}
        if not isinstance(data, dict):
            raise ValueError(f"{path}: expected a mapping of training options")
        return cls.make(**{**data, **overrides})

    @classmethod
    def make(cls, **values) -> "TrainConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(values) - names
        if unknown:
            raise ValueError(f"unknown training option(s): {sorted(unknown)}")
        return cls(**values)

    def steps_per_epoch(self, n_pairs: int) -> int:
        return -(-n_pairs // self.batch_size)
