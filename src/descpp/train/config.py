"""Training configuration: the authors' defaults, overridable from YAML and flags."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path


@dataclass
class TrainConfig:
    preset: str = "orb"
    data: str = ""                  # "homography:DIR" or "megadepth:ROOT"
    mix_data: str | None = None     # "KIND:WHERE@SHARE": that share of the pairs from a second source, e.g.
                                    # "megadepth:ROOT@0.25" (depth pairs beside --data's homography pairs)
    out: str = "runs/train"
    val: str | None = None          # folder of held-out images for the per-epoch MMA
    block: str = "mamba-afts"
    init: str | None = None         # start from these weights (a .safetensors, an authors' .pt, "default",
                                    # a registry name) instead of the identity; --resume takes precedence
    dropout: float | None = None    # None: the preset's (0.1, the authors')
    lr: float = 1e-3
    weight_decay: float = 0.01
    grad_clip: float | None = None  # clip the global gradient norm to this (None: no clipping)
    warmup_steps: int = 500
    min_lr_ratio: float = 0.01      # cosine decay to 1 % of lr
    batch_size: int = 16            # pairs per optimiser step (over all processes)
    epochs: int = 50
    pairs_per_epoch: int = 800      # homography data; MegaDepth uses 300 pairs per scene
    max_steps: int | None = None    # stop early (the schedule still spans all epochs)
    seed: int = 42
    crop: int = 512
    max_keypoints: int = 2048
    boost_weight: float = 1.0
    loss_bins: int = 10             # FastAP histogram bins over [0, max distance] (the paper: 10)
    binary_loss: str = "ste"        # ORB: "ste" (sign forward, tanh gradient; the authors') or "tanh"
                                    # (loss on the tanh values: a bit's move towards flipping shows)
    nce_weight: float = 0.0         # weight of the softmax term over the other view (0: the paper's loss)
    nce_temperature: float = 0.05
    unmatched_weight: float = 0.0   # weight of the term for keypoints without a correspondence
    unmatched_margin: float = 0.3   # similarity (a.b / D for ORB, cosine for float) they must stay below
    bf16: bool | str = "auto"     # bf16 autocast: True, False, or "auto" (on CUDA, and on CPUs that
                                    # multiply bf16 natively: AMX / AVX512-BF16; elsewhere it is emulated, slower)
    resample: bool = False          # new random views every epoch (re-extracts features)
    motion_blur: bool = False
    identity_fraction: float = 0.0  # homography data: pairs with photometric change only
    warp: str = "corners"           # homography data: "corners" (roll ±30, zoom 0.7-1.4, corner shifts)
                                    # or "orbit" (a camera orbiting the plane, the three ranges below)
    max_rotation_deg: float = 180.0 # orbit: in-plane roll drawn uniformly in ±this
    max_zoom: float = 2.0           # orbit: zoom drawn log-uniformly in [1/this, this]
    max_tilt_deg: float = 70.0      # orbit: out-of-plane tilt drawn in [0, this]
    orbit_fraction: float | None = None  # homography data: share of the warped pairs drawn by the orbit,
                                    # the rest by the corners (None: all by ``warp``)
    zoom_fraction: float = 0.0      # homography data: share of the warped pairs drawn as strong zooms
                                    # (1.41-2x in or out for max_zoom 2, any roll, tilt to 15 degrees)
    clean_reference: bool = False   # homography data: photometric change on view B only
    geometry_jitter: bool = False   # each view's geometry inputs under a random similarity (rotation,
                                    # scale, shift) of the keypoint frame: inputs.jitter_geometry
    scale_jitter: float = 1.0       # each view's scale inputs times its own factor, log-uniform in
                                    # [1/this, this] (1: off): inputs.jitter_scale
    shared_roll: bool = False       # both views' geometry inputs under one random roll of the keypoint
                                    # frame (the pair as a rolled camera sees it): train/objective.pair_inputs
    roll_ensemble: int | None = None  # train (and validate) the mean of the network over K rolls of the
                                    # keypoint frame (roll_ensemble.RollEnsemble; stored with the weights); None: the init's
    blind_geometry: str | None = None  # comma-separated geometry columns the network is fed as zeros
                                    # (ModelConfig.blind_geometry), e.g. "x,y,orientation"
    geometry_frame: str | None = None  # "image" or "local" (ModelConfig.geometry_frame; None: the init's)
    order_jitter: bool = False      # each view's rows in the Z-order of a randomly moved pixel frame
                                    # (roll, zoom, shift), as real views order them: inputs.jittered_zorder
    snapshot_every: int | None = None  # steps: also keep OUT/snapshots/step_XXXXXX.safetensors (weights)
    cache: str | None = None        # feature pool folder (default OUT/cache); runs may share one
    checkpoint_every: int = 25      # steps
    val_sequences: int | None = None  # None: every sequence; else half illumination, half viewpoint
    val_warp: str = "orbit"         # viewpoint validation sequences: "orbit" (strong perspective) or "corners"
    val_invariance: bool = True     # validate on the invariance table too (descpp eval invariance)
    tensorboard: bool = False
    threads: int | None = None
    megadepth_allow_pickle: bool = False  # the published scene_info files need it; trust the source

    def __post_init__(self):
        if self.grad_clip is not None and float(self.grad_clip) <= 0:
            raise ValueError(f"grad_clip must be > 0 (or unset), got {self.grad_clip}")
        if int(self.loss_bins) < 1:
            raise ValueError(f"loss_bins must be >= 1, got {self.loss_bins}")
        if self.binary_loss not in ("ste", "tanh"):
            raise ValueError(f"binary_loss must be 'ste' or 'tanh', got {self.binary_loss!r}")
        if float(self.nce_temperature) <= 0:
            raise ValueError(f"nce_temperature must be > 0, got {self.nce_temperature}")
        if self.bf16 not in (True, False, "auto"):
            raise ValueError(f"bf16 must be true, false or 'auto', got {self.bf16!r}")
        if not 0.0 <= float(self.identity_fraction) <= 1.0:
            raise ValueError(f"identity_fraction must be in [0, 1], got {self.identity_fraction}")
        if not float(self.scale_jitter) >= 1.0:
            raise ValueError(f"scale_jitter must be >= 1 (1: off), got {self.scale_jitter}")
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
