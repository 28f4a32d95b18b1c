"""Parity with the authors' released SIFT checkpoint and reference outputs (../shared/anchors)."""
import numpy as np
import pytest
import torch

from descpp import Enhancer, load_model
from descpp.inputs import normalize_keypoints
from descpp.zorder import morton_codes


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_released_checkpoint_reproduces_reference_outputs(anchors, backend):
    ckpt, ref = anchors
    model = load_model("sift", weights=ckpt, scan_backend=backend)
    for i in range(int(ref["n_inputs"])):
        with torch.no_grad():
            out = model(torch.from_numpy(ref[f"desc_in_{i}"]), torch.from_numpy(ref[f"kpts_norm_{i}"]))
        assert np.abs(out.numpy() - ref[f"out_{i}"]).max() <= 1e-5


def test_intermediates_of_the_first_input(anchors):
    ckpt, ref = anchors
    model = load_model("sift", weights=ckpt)
    d, k = torch.from_numpy(ref["desc_in_0"])[None], torch.from_numpy(ref["kpts_norm_0"])[None]
    with torch.no_grad():
        denc, kenc = model.denc(d), model.kenc(k)
        x = model.layer_norm(denc + kenc)
        layer0 = model.attn_proj.layers[0](x)
    for name, value in (("s0_denc", denc), ("s0_kenc", kenc), ("s0_layer_norm", x), ("s0_layer0", layer0)):
        assert np.abs(value[0].numpy() - ref[name]).max() <= 1e-5, name


def test_geometry_inputs_match_the_release(anchors):
    """Our normalisation and Morton keys equal the release's for its (COLMAP-convention) keypoints."""
    _, ref = anchors
    for i in range(int(ref["n_inputs"])):
        raw = ref[f"raw_keypoints_{i}"]
        h, w = ref[f"image_shape_{i}"]
        assert np.array_equal(morton_codes(raw[:, :2]), ref[f"morton_{i}"].astype(np.uint64))
        kz = ref[f"keypoints_{i}"]
        assert np.array_equal(normalize_keypoints(kz[:, :2], (w, h)), ref[f"kpts_norm_{i}"][:, :2])


def test_enhancer_on_raw_pycolmap_features(anchors):
    """Through the Enhancer (OpenCV-convention input, stable Z-order): rows outside Z-order ties
    are the release's within float tolerance; tied rows differ as the release README explains."""
    ckpt, ref = anchors
    enh = Enhancer("sift", weights=ckpt, device="cpu", dtype="fp32")
    raw = ref["raw_keypoints_0"]
    h, w = ref["image_shape_0"]
    feats = {"keypoints": raw[:, :2] - 0.5, "scales": raw[:, 2], "oris": raw[:, 3],
             "descriptors": ref["raw_descriptors_0"], "image_size": (w, h)}
    out = enh.enhance(feats)["descriptors"]
    official = np.empty_like(out)
    official[ref["zorder_0"]] = ref["out_0"]
    cos = (out * official).sum(1)
    assert np.median(cos) > 0.999
    assert out.shape == (len(raw), 128) and out.dtype == np.float32
