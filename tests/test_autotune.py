"""dtype="auto": measured once per CPU model / torch / preset / threads, then cached."""
import json

import pytest
import torch

from descpp import autotune
from descpp.api import Enhancer


@pytest.fixture
def home(tmp_path, monkeypatch):
    monkeypatch.setenv("DESCPP_HOME", str(tmp_path))
    return tmp_path


def test_auto_picks_the_faster_dtype_and_caches_it(home, monkeypatch):
    calls = []
    monkeypatch.setattr(autotune, "native_bf16", lambda: True)

    def fake(model):
        calls.append(model.config.preset)
        return {"fp32": 0.040, "bf16": 0.090}  # bf16 slower, as measured on an AMX CPU at N = 1000-2000

    monkeypatch.setattr(autotune, "measure", fake)
    assert Enhancer("orb", weights=None, device="cpu").dtype == "fp32"
    assert Enhancer("orb", weights=None, device="cpu").dtype == "fp32"
    assert calls == ["orb"]  # the second Enhancer read the cache
    stored = json.loads((home / "dtype.json").read_text())
    assert stored[autotune.cache_key("orb")]["dtype"] == "fp32"
    monkeypatch.setattr(autotune, "measure", lambda model: {"fp32": 0.05, "bf16": 0.02})
    assert Enhancer("sift", weights=None, device="cpu").dtype == "bf16"  # its own key


def test_no_native_bf16_means_fp32_without_measuring(home, monkeypatch):
    monkeypatch.setattr(autotune, "native_bf16", lambda: False)
    monkeypatch.setattr(autotune, "measure", lambda model: pytest.fail("must not measure"))
    assert Enhancer("orb", weights=None, device="cpu").dtype == "fp32"
    assert not (home / "dtype.json").exists()


def test_real_measurement_times_the_network_it_is_given():
    """The timer runs the forward it claims to: 40x the keypoints takes clearly longer, in both dtypes."""
    model = Enhancer("sift", weights=None, device="cpu", dtype="fp32").model
    for dtype in ("fp32", "bf16"):
        small = min(autotune.time_forward(model, dtype, 50, repeats=1) for _ in range(3))
        large = min(autotune.time_forward(model, dtype, 2000, repeats=1) for _ in range(3))
        assert large > 3 * small, (dtype, small, large)


def test_explicit_dtype_is_kept(home, monkeypatch):
    monkeypatch.setattr(autotune, "measure", lambda model: pytest.fail("must not measure"))
    assert Enhancer("orb", weights=None, device="cpu", dtype="bf16").dtype == "bf16"
    with pytest.raises(ValueError, match="dtype must be"):
        Enhancer("orb", weights=None, device="cpu", dtype="fp16")
