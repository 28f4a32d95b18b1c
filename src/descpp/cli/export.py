"""``descpp export``: ONNX or TorchScript files of a preset's network (see :mod:`descpp.export`)."""
from __future__ import annotations

import json

from ..api import load_model
from ..export import compare_export, export_onnx, export_torchscript
from ..model.quantized import quantize_int8
from ..weights import default_weights_path


def register(sub):
    p = sub.add_parser("export", help="export to ONNX or TorchScript")
    p.add_argument("--preset", default="orb")
    p.add_argument("--weights", default="default", help="'default', a .safetensors or an authors' .pt")
    p.add_argument("--format", choices=("onnx", "torchscript"), default="onnx")
    p.add_argument("--out", required=True)
    p.add_argument("--scan", choices=("op", "chunked"), default="op",
                   help="TorchScript only: call descpp's fused Mamba operators (the C++ kit registers "
                        "them) or record the plain-PyTorch chunked scan (loads in any LibTorch)")
    p.add_argument("--dtype", choices=("fp32", "int8"), default="fp32",
                   help="TorchScript only: int8 records the dynamically quantised linear layers "
                        "(dtype='int8'), which the C++ kit's LibTorch runs as they are")
    p.add_argument("--roll-ensemble", type=int, default=None, metavar="K",
                   help="the graph averages the network over K rolls of the keypoint frame (K times the cost; "
                        "default: as the weights were trained): rolls of 360/K degrees leave its output as it is")
    p.add_argument("--check", action="store_true", help="compare the export with PyTorch at N = 1, 100, 1500")
    p.add_argument("--runtime", choices=("onnxruntime", "opencv"), default="onnxruntime",
                   help="what runs the ONNX graph for --check (opencv: cv2.dnn, OpenCV >= 5)")
    p.set_defaults(func=run)


def run(args) -> int:
    weights = args.weights
    if weights == "default" and default_weights_path(args.preset) is None:
        raise FileNotFoundError(f"no shipped weights for {args.preset!r}; pass --weights FILE")
    if args.dtype == "int8" and args.format != "torchscript":
        raise ValueError("--dtype int8 exports TorchScript only: ONNX Runtime ran our graph ~4x slower than "
                         "PyTorch and its own int8 quantisation no faster (docs/runtime.md)")
    model = load_model(args.preset, weights, **({} if args.roll_ensemble is None else
                                                {"roll_ensemble": args.roll_ensemble}))
    if args.dtype == "int8":
        model = quantize_int8(model)
    path = export_onnx(model, args.out) if args.format == "onnx" else \
        export_torchscript(model, args.out, args.scan)
    report = {"out": str(path), "format": args.format, "preset": args.preset, "dtype": args.dtype,
              "roll_ensemble": model.config.roll_ensemble}
    if args.check:
        report["check"] = {str(n): compare_export(model, path, args.format, n, args.runtime)
                           for n in (1, 100, 1500)}
    print(json.dumps(report))
    return 0
