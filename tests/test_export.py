import json

import numpy as np
import pytest
import torch

from descpp import Enhancer
from descpp.export import compare_export, export_onnx, export_torchscript

from .conftest import random_features, random_model

SIZES = (1, 17, 300, 1200)


@pytest.fixture(scope="module")
def orb_model():
    return random_model("orb")


@pytest.mark.slow
def test_onnx_matches_pytorch_at_every_length(orb_model, tmp_path_factory):
    pytest.importorskip("onnxruntime")
    import onnx

    path = export_onnx(orb_model, tmp_path_factory.mktemp("onnx") / "orb.onnx")
    graph = onnx.load(str(path)).graph
    assert [i.name for i in graph.input] == ["descriptors", "keypoints"]
    assert [o.name for o in graph.output] == ["enhanced"]
    assert graph.input[0].type.tensor_type.shape.dim[0].dim_param  # symbolic N
    assert len(graph.node) < 5000  # the scan is not unrolled over N
    for n in SIZES:
        r = compare_export(orb_model, path, "onnx", n)
        assert r["bit_agreement"] >= 0.999 and r["max_abs"] < 1e-4, (n, r)
    import cv2

    if int(cv2.__version__.split(".")[0]) >= 5:  # OpenCV's DNN (what a C++ ORB-SLAM links already)
        for n in (1, 300):
            r = compare_export(orb_model, path, "onnx", n, runtime="opencv")
            assert r["bit_agreement"] >= 0.999 and r["max_abs"] < 1e-4, (n, r)


@pytest.mark.parametrize("scan", ["op", "chunked"])
def test_torchscript_matches_pytorch_at_every_length(tmp_path, scan):
    for preset in ("orb", "sift"):
        model = random_model(preset, seed=1)
        path = export_torchscript(model, tmp_path / f"{preset}.pt", scan=scan)
        graph = str(torch.jit.load(str(path)).inlined_graph)
        assert ("descpp::mamba_scan_gated" in graph) == (scan == "op")
        for n in SIZES:
            r = compare_export(model, path, "torchscript", n)
            if preset == "orb":
                assert r["bit_agreement"] >= 0.999, (n, r)
            else:
                assert r["min_cosine"] >= 0.9999, (n, r)


def test_bf16_agrees_with_fp32():
    fp32 = Enhancer.from_model(random_model("orb"), device="cpu", dtype="fp32")
    bf16 = Enhancer.from_model(fp32.model, dtype="bf16")
    feats = random_features(1500)
    a = np.unpackbits(fp32.enhance(feats)["descriptors"])
    b = np.unpackbits(bf16.enhance(feats)["descriptors"])
    assert (a == b).mean() >= 0.995
    sift32 = Enhancer.from_model(random_model("sift"), device="cpu", dtype="fp32")
    sift16 = Enhancer.from_model(sift32.model, dtype="bf16")
    f = random_features(800, "sift")
    cos = (sift32.enhance(f)["descriptors"] * sift16.enhance(f)["descriptors"]).sum(1)
    assert cos.min() >= 0.999


def test_int8_torchscript_export_runs_the_int8_network(tmp_path, capsys):
    """``descpp export --dtype int8`` records the quantised layers: the file gives the eager int8
    network's output exactly, and ONNX int8 is refused with the reason."""
    from descpp.cli import main
    from descpp.export import load_torchscript
    from descpp.model.quantized import int8_supported, quantize_int8

    if not int8_supported():
        pytest.skip("no quantised CPU backend in this torch")
    out = tmp_path / "orb_int8.pt"
    assert main(["export", "--preset", "orb", "--format", "torchscript", "--dtype", "int8", "--out", str(out),
                 "--check"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["dtype"] == "int8" and all(c["bit_agreement"] == 1.0 for c in report["check"].values())
    loaded = load_torchscript(out)
    eager = quantize_int8(Enhancer("orb", device="cpu", dtype="fp32").model)
    assert any("quantized" in str(node.kind()) for node in loaded.inlined_graph.nodes())
    d = torch.randn(700, 256).sign()
    k = torch.rand(700, 4) - 0.5
    with torch.inference_mode():
        torch.testing.assert_close(loaded(d, k), eager(d, k))
    assert main(["export", "--preset", "orb", "--format", "onnx", "--dtype", "int8", "--out",
                 str(tmp_path / "x.onnx")]) == 2
    assert "TorchScript only" in capsys.readouterr().err


def test_export_roll_ensemble_of_the_shipped_file(tmp_path, capsys):
    """``descpp export --roll-ensemble 4`` puts the mean over four rolls into the graph: the file
    agrees with the ensemble in PyTorch and, unlike the single network, ignores a quarter roll of
    its geometry inputs."""
    from descpp.cli import main
    from descpp.export import load_torchscript
    from descpp.inputs import generated_inputs, roll_geometry

    out = tmp_path / "orb_roll4.pt"
    assert main(["export", "--preset", "orb", "--format", "torchscript", "--roll-ensemble", "4", "--out", str(out),
                 "--check"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["roll_ensemble"] == 4 and all(c["bit_agreement"] == 1.0 for c in report["check"].values())
    single = Enhancer("orb", device="cpu", dtype="fp32").model
    loaded = load_torchscript(out)
    d, k = generated_inputs(single.config, 500, seed=1)
    turned = roll_geometry(k, single.config, np.pi / 2)
    with torch.inference_mode():
        torch.testing.assert_close(loaded(d, turned), loaded(d, k), atol=1e-4, rtol=0)
        moved = ((single(d, turned) >= 0) != (single(d, k) >= 0)).float().mean()
    assert moved > 0.001  # the shipped single network does move under that roll
