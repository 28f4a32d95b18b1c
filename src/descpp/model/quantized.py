"""``dtype="int8"``: the network with dynamically quantised int8 linear layers (CPU).

PyTorch's dynamic quantisation stores each linear layer's weights as int8 (one scale per output
channel) and quantises the activations per call, so the matrix products run in int8 through the
CPU backend; everything else (the Mamba scan, the convolution, LayerNorms, the AFT softmaxes)
stays float32. A Linear followed by a ReLU (the MLPs) becomes one fused int8 LinearReLU, saving a
pass over its output. The weights are packed for oneDNN where this torch has it, else for
x86 / fbgemm: the kernel is chosen when the weights are packed. On AMD EPYC (AVX2) oneDNN's kernels
ran the ORB network 3-7 % faster than x86's and the fused ReLU another 3-8 % (docs/runtime.md).
Three layers keep float weights:

- ``final_proj``: its output is the descriptor itself (ORB takes its sign), so its rounding flips
  bits directly (on the shipped ORB weights it caused a fifth of int8's bit changes);
- ``dt_proj`` and ``fuse_score``: their weights are read as tensors by the fused kernels, not
  called as modules.
"""
from __future__ import annotations

import copy
import warnings

import torch
from torch import nn

FLOAT_LAYERS = ("final_proj", "dt_proj", "fuse_score")
ENGINES = ("onednn", "x86", "fbgemm")  # in order of preference


def int8_supported() -> bool:
    """Whether this torch build has a CPU backend for dynamically quantised linear layers."""
    return int8_engine() is not None


def int8_engine() -> str | None:
    """The quantised engine ``quantize_int8`` packs weights for (None: this torch has none)."""
    return next((e for e in ENGINES if e in torch.backends.quantized.supported_engines), None)


def int8_layers(model: nn.Module) -> list[str]:
    """Names of the linear layers that ``quantize_int8`` converts."""
    # exactly nn.Linear: MultiheadAttention's out_proj (a subclass) is read as a tensor too
    return [name for name, m in model.named_modules()
            if type(m) is nn.Linear and not name.endswith(FLOAT_LAYERS)]


def linear_relu_pairs(model: nn.Module, names: list[str] | None = None) -> list[list[str]]:
    """[Linear, ReLU] name pairs of ``names`` (default: ``int8_layers``) followed by a ReLU in the
    same Sequential."""
    names = set(int8_layers(model) if names is None else names)
    return [[f"{name}.{i}", f"{name}.{i + 1}"] for name, m in model.named_modules() if isinstance(m, nn.Sequential)
            for i in range(len(m) - 1) if f"{name}.{i}" in names and type(m[i + 1]) is nn.ReLU]


def quantize_int8(model: nn.Module) -> nn.Module:
    """An int8 copy of ``model`` for CPU inference; ``model`` itself is left as it is.

    Raises RuntimeError where this torch build has no quantised CPU backend.
    """
    engine = int8_engine()
    if engine is None:
        raise RuntimeError(f"dtype='int8' needs a quantised CPU backend ({' / '.join(ENGINES)}); this "
                           f"torch build has {torch.backends.quantized.supported_engines}")
    from torch.ao.quantization import fuse_modules, per_channel_dynamic_qconfig, quantize_dynamic

    source = copy.deepcopy(model).cpu().eval()
    names = int8_layers(source)  # a fused pair keeps its Linear's name
    source = fuse_modules(source, linear_relu_pairs(source, names))
    previous = torch.backends.quantized.engine
    torch.backends.quantized.engine = engine  # the weights are packed for the engine set now
    try:
        with warnings.catch_warnings():
            # torch.ao's eager quantisation warns that it will move to torchao; it is what this torch has
            warnings.filterwarnings("ignore", category=UserWarning, module=r"torch\.ao")
            warnings.filterwarnings("ignore", category=DeprecationWarning)
            warnings.filterwarnings("ignore", message=".*quantize_per_tensor.*")
            return quantize_dynamic(source, {name: per_channel_dynamic_qconfig for name in names}, dtype=torch.qint8)
    finally:
        torch.backends.quantized.engine = previous
