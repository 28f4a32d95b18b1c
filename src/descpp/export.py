"""Export to ONNX and TorchScript for C++ runtimes (ORB-SLAM2/3 through ONNX Runtime or LibTorch).

The graph takes the network-ready inputs of :meth:`DescPP.forward` for one image:
``descriptors`` (N, D) float32 (±1 bits for ORB) and ``keypoints`` (N, G) float32 (normalised,
Z-ordered), and returns ``enhanced`` (N, D): tanh values for binary presets, unit vectors for float
ones. Packing, Z-order and un-sorting stay with the caller (see integrations/orbslam). N is
dynamic and the scan is not unrolled over N: it runs the exportable chunked scan. Weights trained
as a roll ensemble (``config.roll_ensemble`` K > 1) are exported as they run: the graph holds the
K rolls of the keypoint frame and their mean, so a caller feeds it the plain inputs.
"""
from __future__ import annotations

from pathlib import Path

import torch

from .inputs import generated_inputs
from .model import DescPP
from .roll_ensemble import with_roll_ensemble


class _Single(torch.nn.Module):
    """One image's forward as the weights run: the network, or its roll ensemble."""

    def __init__(self, model: DescPP):
        super().__init__()
        self.net = with_roll_ensemble(model, model.config)

    def forward(self, descriptors: torch.Tensor, keypoints: torch.Tensor) -> torch.Tensor:
        return self.net(descriptors, keypoints)


def _check_image_frame(model: DescPP) -> None:
    """The graph's callers (the C++ kit) compute image-frame geometry inputs only."""
    if model.config.geometry_frame != "image":
        raise ValueError(f"these weights read {model.config.geometry_frame}-frame geometry, which the C++ kit "
                         "does not compute: only image-frame networks can be exported")


def export_onnx(model: DescPP, out: str | Path, opset: int = 18) -> Path:
    """Write an ONNX graph with a dynamic keypoint count."""
    _check_image_frame(model)
    model = model.eval().set_scan_backend("torch")
    wrapper = _Single(model).eval()
    n = torch.export.Dim("num_keypoints", min=1, max=1 << 20)
    torch.onnx.export(wrapper, generated_inputs(model.config, 64), str(out), dynamo=True, opset_version=opset,
                      input_names=["descriptors", "keypoints"], output_names=["enhanced"],
                      dynamic_shapes={"descriptors": {0: n}, "keypoints": {0: n}},
                      external_data=False, optimize=True, verbose=False)
    model.set_scan_backend("auto")
    return Path(out)


def export_torchscript(model: DescPP, out: str | Path, scan: str = "op") -> Path:
    """Write a TorchScript module (``torch.jit.load`` / LibTorch ``torch::jit::load``).

    ``scan="op"`` records each Mamba branch's fused kernels as calls of the operators
    ``descpp::mamba_conv_silu`` and ``descpp::mamba_scan_gated`` (:mod:`descpp.ops.fused`): loading
    the file needs them registered (``import descpp`` in Python; the C++ kit's library in
    LibTorch). ``scan="chunked"`` records the pure-PyTorch chunked scan instead: any LibTorch
    loads it, about 3x slower (ORB, N = 1000-2000).
    """
    if scan not in ("op", "chunked"):
        raise ValueError(f"scan must be 'op' or 'chunked', got {scan!r}")
    _check_image_frame(model)
    model = model.eval().set_scan_backend("op" if scan == "op" else "torch")
    with torch.no_grad():
        traced = torch.jit.trace(_Single(model), generated_inputs(model.config, 64), check_trace=False)
    traced.save(str(out))
    model.set_scan_backend("auto")
    return Path(out)


def run_exported(path: str | Path, fmt: str, d: torch.Tensor, k: torch.Tensor,
                 runtime: str = "onnxruntime") -> torch.Tensor:
    """The exported graph on (N, D), (N, G) inputs; ONNX runs in ``onnxruntime`` or ``opencv``
    (OpenCV's DNN module, 5.x: 4.x rejects the dynamic keypoint count)."""
    if fmt == "onnx" and runtime == "opencv":
        import cv2

        net = cv2.dnn.readNetFromONNX(str(path))
        net.setInput(d.numpy(), "descriptors")
        net.setInput(k.numpy(), "keypoints")
        return torch.from_numpy(net.forward("enhanced"))
    if fmt == "onnx":
        import onnxruntime as ort

        sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        out = sess.run(["enhanced"], {"descriptors": d.numpy(), "keypoints": k.numpy()})[0]
        return torch.from_numpy(out)
    with torch.no_grad():
        return load_torchscript(path)(d, k)


def load_torchscript(path: str | Path) -> torch.jit.ScriptModule:
    """``torch.jit.load`` of an exported file. An int8 file packs its weights as it loads, for the
    quantised engine set then: this loads it for the engine ``quantize_int8`` uses, so its output
    bits are ``Enhancer(dtype="int8")``'s (under another engine ~0.05 % of them differ)."""
    from .model.quantized import int8_engine

    previous, engine = torch.backends.quantized.engine, int8_engine()
    if engine is not None:
        torch.backends.quantized.engine = engine
    try:
        return torch.jit.load(str(path))
    finally:
        torch.backends.quantized.engine = previous


def compare_export(model: DescPP, path, fmt: str, n: int, runtime: str = "onnxruntime") -> dict:
    """Agreement of the exported graph with PyTorch (the network as its weights run, a roll
    ensemble included) at N = ``n`` (bit agreement / min cosine)."""
    d, k = generated_inputs(model.config, n, seed=n)
    with torch.no_grad():
        ref = _Single(model.set_scan_backend("auto"))(d, k)
    out = run_exported(path, fmt, d, k, runtime)
    if model.config.binary:
        return {"bit_agreement": float(((out >= 0) == (ref >= 0)).float().mean()),
                "max_abs": float((out - ref).abs().max())}
    return {"min_cosine": float((out * ref).sum(-1).min()), "max_abs": float((out - ref).abs().max())}
