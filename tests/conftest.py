import os
from pathlib import Path

import numpy as np
import pytest

SHARED = Path(os.environ.get("DESCPP_SHARED", Path(__file__).resolve().parents[1] / ".." / "shared"))
ANCHORS = SHARED / "anchors"


@pytest.fixture(scope="session", autouse=True)
def _private_descpp_home(tmp_path_factory):
    """Keep the tests' caches (fetched weights, the measured dtype choice) out of the user's."""
    old = os.environ.get("DESCPP_HOME")
    os.environ["DESCPP_HOME"] = str(tmp_path_factory.mktemp("descpp_home"))
    yield
    if old is None:
        os.environ.pop("DESCPP_HOME", None)
    else:
        os.environ["DESCPP_HOME"] = old


@pytest.fixture(scope="session")
def anchors():
    ckpt, ref = ANCHORS / "DescPP_SIFT.pt", ANCHORS / "descpp_sift_parity.npz"
    if not (ckpt.is_file() and ref.is_file()):
        pytest.skip("../shared/anchors is not present")
    return ckpt, np.load(ref)


@pytest.fixture(scope="session")
def astronaut():
    from skimage import data

    return data.astronaut()


@pytest.fixture(scope="session")
def photo_dir(tmp_path_factory):
    """Four of scikit-image's photos as PNG files, downscaled for speed."""
    import cv2

    from descpp.data.images import write_skimage_photos

    out = tmp_path_factory.mktemp("photos")
    for p in write_skimage_photos(out, ("astronaut.png", "coffee.png", "chelsea.png", "rocket.jpg")):
        img = cv2.imread(str(p))
        cv2.imwrite(str(p), cv2.resize(img, (320, 240), interpolation=cv2.INTER_AREA))
    return out


@pytest.fixture(scope="session")
def synth_hpatches(photo_dir, tmp_path_factory):
    from descpp.data.hpatches import synthesize

    out = tmp_path_factory.mktemp("hpatches")
    synthesize(photo_dir, out, seed=3, max_side=320)
    return out


def random_model(preset="orb", seed=0, **overrides):
    """A network with PyTorch's default (random) init in every Linear.

    Untrained models built by descpp start at the identity (see ``DescPP.reset_to_identity``),
    under which ordering, export and dtype tests would pass trivially.
    """
    import torch

    from descpp import load_model

    torch.manual_seed(seed)
    model = load_model(preset, **overrides)
    for m in model.modules():
        if isinstance(m, torch.nn.Linear):
            m.reset_parameters()
    return model


def random_features(n, preset="orb", size=(640, 480), seed=0):
    rng = np.random.default_rng(seed)
    feats = {
        "keypoints": (rng.random((n, 2)) * np.array(size)).astype(np.float32),
        "image_size": np.array(size),
        "scales": 1.2 ** rng.integers(0, 8, n).astype(np.float32),
        "oris": rng.uniform(-np.pi, np.pi, n).astype(np.float32),
        "keypoint_scores": rng.random(n).astype(np.float32),
    }
    if preset == "orb":
        feats["descriptors"] = rng.integers(0, 256, (n, 32), dtype=np.uint8)
    else:
        d = rng.standard_normal((n, 128)).astype(np.float32)
        feats["descriptors"] = d / np.linalg.norm(d, axis=1, keepdims=True)
    return feats
