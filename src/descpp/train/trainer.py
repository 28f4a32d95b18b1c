"""The trainer: AdamW, warm-up + cosine, FastAP booster loss, checkpoints and exact resume,
optional bf16 autocast and multi-process data parallelism (torchrun; gloo on CPU, NCCL on GPU)."""
from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist

from ..api import load_model
from ..model import DescPP
from ..weights import save_weights
from .config import TrainConfig
from .objective import STAT_KEYS, pair_inputs, pair_objective
from .validation import SELECT_ON, improves, validate


def lr_factor(step: int, warmup: int, total: int, min_ratio: float) -> float:
    """Linear warm-up to 1, then cosine decay to ``min_ratio`` at ``total`` steps."""
    if step < warmup:
        return (step + 1) / warmup
    progress = min(1.0, (step - warmup) / max(1, total - warmup))
    return min_ratio + (1.0 - min_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


def make_dataset(cfg: TrainConfig, cache_dir: Path):
    """The training pairs of ``cfg.data`` (with ``cfg.mix_data``'s share from a second source) and the
    pairs of an epoch."""
    dataset, n_pairs = _source(cfg, cfg.data, cache_dir)
    if cfg.mix_data is None:
        return dataset, n_pairs
    from ..data.mixed_pairs import MixedPairs

    spec, share = cfg.mix_source()
    other, _ = _source(cfg, spec, cache_dir / "mix")
    return MixedPairs(dataset, other, share, cfg.seed), n_pairs


def _source(cfg: TrainConfig, spec: str, cache_dir: Path):
    kind, _, where = spec.partition(":")
    extractor = {"orb": "orb", "sift": "sift"}.get(cfg.preset)
    if extractor is None:
        raise ValueError(f"training needs an extractor for preset {cfg.preset!r}; orb and sift have one")
    if kind == "homography":
        from ..data.homography_pairs import HomographyPairs, PairOptions

        opts = PairOptions(cfg.crop, cfg.max_keypoints, extractor, motion_blur=cfg.motion_blur,
                           identity_fraction=cfg.identity_fraction, warp=cfg.warp,
                           max_rotation_deg=cfg.max_rotation_deg, max_zoom=cfg.max_zoom,
                           max_tilt_deg=cfg.max_tilt_deg, clean_reference=cfg.clean_reference,
                           orbit_fraction=cfg.orbit_fraction, zoom_fraction=cfg.zoom_fraction)
        return HomographyPairs(where, opts, cfg.seed, cache_dir), cfg.pairs_per_epoch
    if kind == "megadepth":
        from ..data.megadepth import MegaDepthPairs

        ds = MegaDepthPairs(where, extractor=extractor, crop=cfg.crop, max_keypoints=cfg.max_keypoints,
                            seed=cfg.seed, allow_pickle=cfg.megadepth_allow_pickle)
        return ds, len(ds)
    raise ValueError(f"training data must be 'homography:DIR' or 'megadepth:ROOT', got {spec!r}")


class Trainer:
    def __init__(self, cfg: TrainConfig):
        self.cfg = cfg
        self.out = Path(cfg.out)
        self.world = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        self._owns_group = self.world > 1 and not dist.is_initialized()
        if self._owns_group:
            dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
        self.device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0"))) \
            if torch.cuda.is_available() else torch.device("cpu")
        if cfg.threads:
            torch.set_num_threads(cfg.threads)  # descpp's numba kernels follow it (ops/threads.py)
        torch.manual_seed(cfg.seed)
        overrides = {"block": cfg.block}
        if cfg.dropout is not None:
            overrides["dropout"] = cfg.dropout
        self.model = load_model(cfg.preset, cfg.init, **overrides)
        inputs = {}  # may differ from the init's: the same weights, fed other geometry inputs
        if cfg.blind_geometry is not None:
            inputs["blind_geometry"] = tuple(c.strip() for c in cfg.blind_geometry.split(",") if c.strip())
        if cfg.geometry_frame is not None:
            inputs["geometry_frame"] = cfg.geometry_frame
        if cfg.roll_ensemble is not None:
            inputs["roll_ensemble"] = cfg.roll_ensemble
        if cfg.context_radius is not None:
            inputs["context_radius"] = float(cfg.context_radius)
        if inputs:
            state = self.model.state_dict()
            self.model = DescPP(self.model.config.replace(**inputs))
            self.model.load_state_dict(state)
        self.model = self.model.to(self.device).train()
        self.binary = self.model.config.binary
        self.opt = torch.optim.AdamW(self.model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        self.dataset, self.n_pairs = make_dataset(cfg, Path(cfg.cache) if cfg.cache else self.out / "cache")
        self.steps_per_epoch = cfg.steps_per_epoch(self.n_pairs)
        self.total_steps = cfg.epochs * self.steps_per_epoch
        self.step = 0
        self.best_val: float | None = None  # best validation SELECT_ON of the enhanced descriptors
        self.writer = None

    # -- checkpoints ----------------------------------------------------------------------------
    def save_checkpoint(self):
        """Model, optimiser and RNG state (safetensors + JSON) for an exact resume."""
        from safetensors.torch import save_file

        if self.rank != 0:
            return
        self.out.mkdir(parents=True, exist_ok=True)
        tensors = {f"model/{k}": v.detach().cpu().contiguous() for k, v in self.model.state_dict().items()}
        state = self.opt.state_dict()
        for i, s in state["state"].items():
            for k, v in s.items():
                tensors[f"opt/{i}/{k}"] = v.detach().cpu().contiguous().reshape(v.shape)
        tensors["rng/torch"] = torch.get_rng_state()
        meta = {"step": str(self.step), "config": json.dumps(self.cfg.__dict__),
                "best_val": json.dumps(self.best_val),
                "param_groups": json.dumps(state["param_groups"]),
                "model_config": self.model.config.to_json()}
        tmp = self.out / "checkpoint.tmp"
        save_file(tensors, str(tmp), metadata=meta)
        tmp.replace(self.out / "checkpoint.safetensors")
        save_weights(self.model, self.out / "model.safetensors",
                     {"steps": str(self.step), "data": self.cfg.data})

    def load_checkpoint(self, path: Path):
        from safetensors import safe_open

        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata()
            tensors = {k: f.get_tensor(k) for k in f.keys()}
        self.model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model/")})
        opt_state: dict = {}
        for k, v in tensors.items():
            if k.startswith("opt/"):
                _, i, name = k.split("/", 2)
                opt_state.setdefault(int(i), {})[name] = v
        self.opt.load_state_dict({"state": opt_state, "param_groups": json.loads(meta["param_groups"])})
        torch.set_rng_state(tensors["rng/torch"])
        self.step = int(meta["step"])
        self.best_val = json.loads(meta.get("best_val", "null"))

    # -- one optimiser step ---------------------------------------------------------------------
    def pair_indices(self, step: int) -> list[int]:
        """The pairs of ``step`` for this process (a fixed shuffle per epoch, sharded by rank)."""
        epoch, k = divmod(step, self.steps_per_epoch)
        order = np.random.default_rng([self.cfg.seed, epoch]).permutation(self.n_pairs)
        batch = order[k * self.cfg.batch_size:(k + 1) * self.cfg.batch_size]
        return [int(i) for i in batch[self.rank::self.world]]

    def get_pair(self, index: int, step: int):
        epoch = step // self.steps_per_epoch
        return self.dataset.get(index, epoch_key=epoch + 1 if self.cfg.resample else 0)

    def train_step(self) -> dict:
        cfg, model = self.cfg, self.model
        t_start = time.perf_counter()
        def rng(i, stream, wanted):  # one generator per pair and step: a resumed run draws the same
            return np.random.default_rng([cfg.seed, self.step, i, stream]) if wanted else None
        pairs = [pair_inputs(self.get_pair(i, self.step), model.config, rng(i, 7, cfg.geometry_jitter),
                             rng(i, 11, cfg.order_jitter), rng(i, 13, cfg.shared_roll),
                             rng(i, 17, cfg.scale_jitter > 1.0), cfg.scale_jitter,
                             rng(i, 19, cfg.zoom_jitter > 1.0), cfg.zoom_jitter)
                 for i in self.pair_indices(self.step)]
        timings = {"data": time.perf_counter() - t_start, "forward": 0.0, "loss": 0.0, "backward": 0.0}
        pairs = [p for p in pairs if len(p[2].anchors) + len(p[3].anchors) > 0]  # views sharing no keypoint
        n_anchor = torch.tensor([float(sum(len(p[2].anchors) + len(p[3].anchors) for p in pairs))])
        if self.world > 1:
            dist.all_reduce(n_anchor)
        denom = max(float(n_anchor), 1.0)
        for g in self.opt.param_groups:
            g["lr"] = cfg.lr * lr_factor(self.step, cfg.warmup_steps, self.total_steps, cfg.min_lr_ratio)
        self.opt.zero_grad(set_to_none=False)
        sums = torch.zeros(len(STAT_KEYS) + 1, dtype=torch.float64)  # loss, then STAT_KEYS
        for views in pairs:
            loss, stats = pair_objective(model, views, cfg, self.device, timings)
            sums += torch.tensor([loss.item(), *(stats[k] for k in STAT_KEYS)], dtype=torch.float64)
            if loss.requires_grad:  # a pair whose views share no keypoint adds nothing
                t_back = time.perf_counter()
                (loss / denom).backward()
                timings["backward"] += time.perf_counter() - t_back
        t_opt = time.perf_counter()
        if self.world > 1:
            for p in model.parameters():
                dist.all_reduce(p.grad)
            dist.all_reduce(sums)
        limit = float("inf") if cfg.grad_clip is None else float(cfg.grad_clip)
        grad_norm = float(torch.nn.utils.clip_grad_norm_(model.parameters(), limit))
        self.opt.step()
        timings["optimiser"] = time.perf_counter() - t_opt  # gradient all-reduce, clipping and the step
        self.step += 1
        s = (sums / denom).tolist()
        return {"step": self.step, "loss": s[0], **dict(zip(STAT_KEYS, s[1:])),
                "anchors": int(n_anchor), "lr": self.opt.param_groups[0]["lr"], "grad_norm": grad_norm,
                "time_s": timings}

    # -- validation -----------------------------------------------------------------------------
    def validate(self) -> dict | None:
        if not self.cfg.val or self.rank != 0:
            return None
        try:
            return validate(self.model.eval(), self.cfg, self.out, self.device)
        finally:
            self.model.train()

    # -- the loop -------------------------------------------------------------------------------
    def fit(self, resume: bool = False) -> dict:
        from tqdm import tqdm

        ckpt = self.out / "checkpoint.safetensors"
        if resume and ckpt.is_file():
            self.load_checkpoint(ckpt)
        self.out.mkdir(parents=True, exist_ok=True)
        if self.cfg.tensorboard and self.rank == 0:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(str(self.out / "tb"))
        last_step = self.total_steps if self.cfg.max_steps is None else min(self.total_steps, self.cfg.max_steps)
        log = open(self.out / "metrics.jsonl", "a") if self.rank == 0 else None
        bar = tqdm(total=last_step, initial=self.step, disable=self.rank != 0, desc="train")
        record: dict = {}
        t0 = time.time()
        if self.step == 0 and self.cfg.val:  # the curve starts at the initial network, a candidate too
            start = {"step": 0, "pairs_seen": 0, **(self.validate() or {})}
            self.keep_if_best(start)
            if log is not None:
                log.write(json.dumps(start) + "\n")
                log.flush()
        while self.step < last_step:
            record = self.train_step()
            record["pairs_seen"] = self.step * self.cfg.batch_size
            record["elapsed_s"] = time.time() - t0
            if self.step % self.steps_per_epoch == 0 or self.step == last_step:
                record.update(self.validate() or {})
                record["epoch"] = self.step // self.steps_per_epoch
                self.keep_if_best(record)
            if self.step % self.cfg.checkpoint_every == 0 or self.step == last_step:
                self.save_checkpoint()
            if self.cfg.snapshot_every and self.step % self.cfg.snapshot_every == 0 and self.rank == 0:
                (self.out / "snapshots").mkdir(exist_ok=True)
                save_weights(self.model, self.out / "snapshots" / f"step_{self.step:06d}.safetensors",
                             {"steps": str(self.step), "pairs_seen": str(record["pairs_seen"]), "data": self.cfg.data})
            if log is not None:
                log.write(json.dumps(record) + "\n")
                log.flush()
            if self.writer is not None:
                for k, v in record.items():
                    if isinstance(v, float):
                        self.writer.add_scalar(k, v, self.step)
            bar.set_postfix(loss=f"{record['loss']:.3f}", ap=f"{record['ap']:.3f}",
                            ap0=f"{record['ap_orig']:.3f}", boost=f"{record['boost']:.3f}")
            bar.update(1)
        bar.close()
        if self.world > 1:
            record["replicas_identical"] = self.replicas_identical()
            if log is not None:
                log.write(json.dumps({"step": self.step, "replicas_identical": record["replicas_identical"]}) + "\n")
            if self._owns_group:
                # every rank leaves the group together: a rank that exits while gloo's threads still
                # serve the others aborts ("terminate called without an active exception")
                dist.barrier()
                dist.destroy_process_group()
        if log is not None:
            log.close()
        return record

    def keep_if_best(self, record: dict):
        """Save ``OUT/best.safetensors`` when this validation may ship and beats the identity and
        every earlier kept step (:func:`~descpp.train.validation.improves`)."""
        if self.rank != 0 or not improves(record, self.best_val):
            return
        val = record[SELECT_ON]
        self.best_val = val
        record["best"] = True
        save_weights(self.model, self.out / "best.safetensors",
                     {"steps": str(self.step), "data": self.cfg.data, SELECT_ON: f"{val:.6f}"})

    def replicas_identical(self) -> bool:
        """Whether every process holds bit-identical parameters (data-parallel sanity check)."""
        import hashlib

        digest = hashlib.sha256()
        for v in self.model.state_dict().values():
            digest.update(v.detach().cpu().contiguous().numpy().tobytes())
        mine = torch.tensor(list(digest.digest()), dtype=torch.int64)
        everyone = [torch.zeros_like(mine) for _ in range(self.world)]
        dist.all_gather(everyone, mine)
        return all(torch.equal(everyone[0], e) for e in everyone)
