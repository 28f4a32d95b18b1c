"""dtype="int8": dynamically quantised linear layers that agree with fp32 on the shipped weights."""
import numpy as np
import pytest
import torch

from descpp import Enhancer
from descpp.binary import unpack_bits
from descpp.model.quantized import FLOAT_LAYERS, int8_engine, int8_layers, int8_supported, linear_relu_pairs, quantize_int8

from .conftest import random_features

pytestmark = pytest.mark.skipif(not int8_supported(), reason="no quantised CPU backend in this torch")


@pytest.fixture(scope="module")
def astronaut_features():
    import skimage.data

    from descpp.features import extract

    image = skimage.data.astronaut()
    return {"orb": extract(image, "orb", n_features=2000), "sift": extract(image, "sift-opencv")}


@pytest.mark.parametrize("preset", ["orb", "sift"])
def test_int8_agrees_with_fp32_on_generated_and_real_features(preset, astronaut_features):
    fp32 = Enhancer(preset, device="cpu", dtype="fp32")
    int8 = Enhancer(preset, device="cpu", dtype="int8")
    for feats in (random_features(1500, preset, seed=3), astronaut_features[preset]):
        a, b = fp32.enhance(feats)["descriptors"], int8.enhance(feats)["descriptors"]
        assert a.dtype == b.dtype and a.shape == b.shape
        if preset == "orb":
            assert (unpack_bits(a) == unpack_bits(b)).mean() >= 0.99
        else:
            assert (a * b).sum(1).mean() >= 0.999  # unit vectors: the mean cosine
            np.testing.assert_allclose(np.linalg.norm(b, axis=1), 1, atol=1e-5)


def test_int8_converts_the_linear_layers_and_leaves_the_model_alone():
    fp32 = Enhancer("orb", device="cpu", dtype="fp32").model
    q = quantize_int8(fp32)
    names = int8_layers(fp32)
    assert len(names) == 24 and not any(n.endswith(FLOAT_LAYERS) for n in names)
    modules = dict(q.named_modules())
    fused = {pair[0] for pair in linear_relu_pairs(fp32)}
    assert len(fused) == 6 and all(type(dict(fp32.named_modules())[b]) is torch.nn.ReLU
                                   for _, b in linear_relu_pairs(fp32))
    assert all(type(modules[n]).__name__ == ("LinearReLU" if n in fused else "Linear")
               and modules[n].__module__.startswith("torch.ao") for n in names)
    assert all(type(m) is torch.nn.Linear for n, m in fp32.named_modules() if n in names)  # untouched
    assert type(modules["final_proj"]) is torch.nn.Linear
    assert torch.backends.quantized.engine != "onednn" or int8_engine() == "onednn"  # the global engine is restored


def test_int8_fused_relu_and_engine_keep_the_outputs():
    """On the preferred engine the fused LinearReLU computes exactly what plain dynamic Linear + ReLU
    does; the engine itself (preferred against torch's default) moves fewer bits than quantising
    does at all (how many bits any int8 rounding flips depends on the weights: the shipped ORB file
    keeps ~99.8 % between engines and ~99.1 % against fp32 on these inputs)."""
    from torch.ao.quantization import per_channel_dynamic_qconfig, quantize_dynamic

    from descpp.inputs import generated_inputs

    model = Enhancer("orb", device="cpu", dtype="fp32").model
    d, k = generated_inputs(model.config, 800, seed=5)

    def plain_on(engine):
        default = torch.backends.quantized.engine
        torch.backends.quantized.engine = engine  # the weights are packed for the engine
        try:
            plain = quantize_dynamic(model, {n: per_channel_dynamic_qconfig for n in int8_layers(model)},
                                     dtype=torch.qint8)
            with torch.inference_mode():
                return plain(d, k)
        finally:
            torch.backends.quantized.engine = default

    with torch.inference_mode():
        ours, exact = quantize_int8(model)(d, k), model(d, k)
    same_engine, default_engine = plain_on(int8_engine()), plain_on(torch.backends.quantized.engine)
    assert (ours.sign() == same_engine.sign()).float().mean() >= 0.9999
    engine_moved = (ours.sign() != default_engine.sign()).float().mean()
    quantising_moved = (default_engine.sign() != exact.sign()).float().mean()
    assert quantising_moved > 0 and engine_moved <= 0.5 * quantising_moved


def test_int8_handles_zero_one_and_many_keypoints():
    enh = Enhancer("orb", device="cpu", dtype="int8")
    for n in (0, 1, 3000):
        out = enh.enhance(random_features(n))
        assert out["descriptors"].shape == (n, 32) and out["descriptors"].dtype == np.uint8
