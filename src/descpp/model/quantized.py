"""``dtype="int8"``: the network with dynamically quantised int8 linear layers (CPU).

PyTorch's dynamic quantisation stores each linear layer's weights as int8 (one scale per output
channel) and quantises the activations per call, so the matrix products run in int8 through the
CPU backend (fbgemm / oneDNN); everything else (the Mamba scan, the convolution, LayerNorms, the
AFT softmaxes) stays float32. Three layers keep float weights:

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


def int8_supported() -> bool:
    """Whether this torch build has a CPU backend for dynamically quantised linear layers."""
    return any(e in torch.backends.quantized.supported_engines for e in ("x86", "fbgemm", "onednn"))


def int8_layers(model: nn.Module) -> list[str]:
    """Names of the linear layers that ``quantize_int8`` converts."""
    # exactly nn.Linear: MultiheadAttention's out_proj (a subclass) is read as a tensor too
    return [name for name, m in model.named_modules()
            if type(m) is nn.Linear and not name.endswith(FLOAT_LAYERS)]


def quantize_int8(model: nn.Module) -> nn.Module:
    """An int8 copy of ``model`` for CPU inference; ``model`` itself is left as it is.

    Raises RuntimeError where this torch build has no quantised CPU backend.
    """
    if not int8_supported():
        raise RuntimeError("dtype='int8' needs a quantised CPU backend (fbgemm / x86 / onednn); this "
                           f"torch build has {torch.backends.quantized.supported_engines}")
    from torch.ao.quantization import per_channel_dynamic_qconfig, quantize_dynamic

    source = copy.deepcopy(model).cpu().eval()
    with warnings.catch_warnings():
        # torch.ao's eager quantisation warns that it will move to torchao; it is what this torch has
        warnings.filterwarnings("ignore", category=UserWarning, module=r"torch\.ao")
        warnings.filterwarnings("ignore", category=DeprecationWarning)
        warnings.filterwarnings("ignore", message=".*quantize_per_tensor.*")
        return quantize_dynamic(source, {name: per_channel_dynamic_qconfig for name in int8_layers(source)},
                                dtype=torch.qint8)
