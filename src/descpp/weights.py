"""Saving and loading weights: our safetensors files and the authors' ``.pt`` checkpoints."""
from __future__ import annotations

from pathlib import Path

import torch

from .config import ModelConfig, get_config
from .hub import REGISTRY, default_weights_path, resolve

FORMAT = "descpp-weights-1"


class CheckpointError(ValueError):
    """A weights file that is corrupt or does not fit the requested model."""


def save_weights(model: torch.nn.Module, path: str | Path, extra: dict[str, str] | None = None):
    """Write ``model``'s parameters and config to a safetensors file."""
    from safetensors.torch import save_file

    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    meta = {"format": FORMAT, "config": model.config.to_json(), **(extra or {})}
    save_file(state, str(path), metadata=meta)


def read_weights(path: str | Path) -> tuple[dict[str, torch.Tensor], ModelConfig | None]:
    """State dict and (for our files) stored config of a ``.safetensors`` or ``.pt`` file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"weights file not found: {path}")
    if path.suffix == ".safetensors":
        from safetensors import SafetensorError, safe_open

        try:
            with safe_open(str(path), framework="pt") as f:
                meta = f.metadata() or {}
                state = {k: f.get_tensor(k) for k in f.keys()}
        except (SafetensorError, OSError, ValueError) as exc:
            raise CheckpointError(f"{path} is not a readable safetensors file: {exc}") from exc
        config = ModelConfig.from_json(meta["config"]) if "config" in meta else None
        return state, config
    try:
        # weights_only: never unpickle arbitrary objects from a foreign file.
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise CheckpointError(f"{path} is not a loadable PyTorch state dict: {exc}") from exc
    if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
        state = state["state_dict"]
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise CheckpointError(f"{path} does not hold a state dict of tensors")
    return state, None


def load_state(model: torch.nn.Module, state: dict[str, torch.Tensor], source: str):
    """Strict load with an error that lists what does not fit."""
    own = model.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    wrong = sorted(k for k in set(own) & set(state) if own[k].shape != state[k].shape)
    if missing or unexpected or wrong:
        parts = []
        if missing:
            parts.append(f"missing {missing[:5]}{' ...' if len(missing) > 5 else ''}")
        if unexpected:
            parts.append(f"unexpected {unexpected[:5]}{' ...' if len(unexpected) > 5 else ''}")
        if wrong:
            parts.append("shape mismatch " + ", ".join(
                f"{k}: file {tuple(state[k].shape)} vs model {tuple(own[k].shape)}" for k in wrong[:5]))
        raise CheckpointError(f"{source} does not fit the {model.config.preset!r} model "
                              f"({model.config.block}): " + "; ".join(parts))
    model.load_state_dict(state, strict=True)


def resolve_config(preset: str, weights: str | Path | None, **overrides) -> tuple[ModelConfig, Path | None]:
    """The config to build and the file to load for ``load_model(preset, weights)``.

    ``weights``: None, ``"default"`` (shipped), ``"authors"`` (the authors' checkpoint of ``preset``,
    fetched on first use), a registry name (``descpp weights list``) or a file path.
    """
    if weights is None:
        return get_config(preset, **overrides), None
    name = f"authors-{preset}" if str(weights) == "authors" else str(weights)
    if name == "default":
        path = default_weights_path(preset)
        if path is None:
            raise FileNotFoundError(f"no shipped weights for preset {preset!r} in this version")
    elif name in REGISTRY:
        entry = REGISTRY[name]
        if entry.preset != preset:
            raise CheckpointError(f"weights {name!r} are for preset {entry.preset!r}, not {preset!r}")
        path = resolve(name)
    else:
        path = Path(weights)
    return get_config(preset, **overrides), path
