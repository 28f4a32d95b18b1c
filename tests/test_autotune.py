"""dtype="auto": measured once per CPU model / torch / preset / threads, then cached."""
import json

import pytest

from descpp import autotune
from descpp.api import Enhancer


@pytest.fixture
def home(tmp_path, monkeypatch):
    monkeypatch.setenv("DESCPP_HOME", str(tmp_path))
    return tmp_path


@pytest.fixture
def no_int8(monkeypatch):
    from descpp.model import quantized

    monkeypatch.setattr(quantized, "int8_supported", lambda: False)


def test_auto_picks_the_faster_dtype_and_caches_it(home, monkeypatch, no_int8):
    calls = []
    monkeypatch.setattr(autotune, "native_bf16", lambda: True)

    def fake(model, dtypes, quantized=None):
        calls.append((model.config.preset, dtypes))
        return {"fp32": 0.040, "bf16": 0.090}  # bf16 slower, as measured on an AMX CPU at N = 1000-2000

    monkeypatch.setattr(autotune, "measure", fake)
    assert Enhancer("orb", weights=None, device="cpu").dtype == "fp32"
    assert Enhancer("orb", weights=None, device="cpu").dtype == "fp32"
    assert calls == [("orb", ("fp32", "bf16"))]  # the second Enhancer read the cache
    stored = json.loads((home / "dtype.json").read_text())
    assert stored[autotune.cache_key("orb")]["seconds"] == {"fp32": 0.040, "bf16": 0.090}
    monkeypatch.setattr(autotune, "measure", lambda model, dtypes, quantized=None: {"fp32": 0.05, "bf16": 0.02})
    assert Enhancer("sift", weights=None, device="cpu").dtype == "bf16"  # its own key


def test_no_native_bf16_and_no_int8_means_fp32_without_measuring(home, monkeypatch, no_int8):
    monkeypatch.setattr(autotune, "native_bf16", lambda: False)
    monkeypatch.setattr(autotune, "measure", lambda *a, **k: pytest.fail("must not measure"))
    assert Enhancer("orb", weights=None, device="cpu").dtype == "fp32"
    assert not (home / "dtype.json").exists()


def test_auto_takes_int8_when_faster_and_accurate(home, monkeypatch):
    from descpp.model.quantized import int8_supported

    if not int8_supported():
        pytest.skip("this torch build has no quantised CPU backend")
    monkeypatch.setattr(autotune, "native_bf16", lambda: False)
    monkeypatch.setattr(autotune, "measure", lambda model, dtypes, quantized=None: {"fp32": 0.05, "int8": 0.03})
    enh = Enhancer("orb", device="cpu")  # the shipped weights: int8 agrees with fp32 on them
    assert enh.dtype == "int8" and enh.forward is not enh.model
    assert autotune.int8_agreement(enh.model, enh.forward) >= autotune.INT8_MIN_BITS
    # a faster int8 that changes too many bits is never chosen, whatever the timings say
    monkeypatch.setattr(autotune, "int8_agreement", lambda model, quantized: 0.95)
    assert Enhancer("orb", device="cpu").dtype == "fp32"
    # nor is int8 where it is slower
    monkeypatch.undo()
    monkeypatch.setenv("DESCPP_HOME", str(home / "other"))
    monkeypatch.setattr(autotune, "native_bf16", lambda: False)
    monkeypatch.setattr(autotune, "measure", lambda model, dtypes, quantized=None: {"fp32": 0.03, "int8": 0.05})
    assert Enhancer("orb", device="cpu").dtype == "fp32"


def test_the_timer_runs_each_network_in_turns_on_n_keypoints_in_its_dtype():
    """time_forwards calls every candidate once a turn (a warm-up turn plus ``repeats``), in an
    order that rotates from turn to turn, on (n, D) / (n, G) inputs of the preset's kind, under
    bf16 autocast exactly for the bf16 entry."""
    import torch

    model = Enhancer("orb", weights=None, device="cpu", dtype="fp32").model
    calls = []

    class Recording(torch.nn.Module):
        config = model.config

        def __init__(self, name):
            super().__init__()
            self.name = name

        def forward(self, d, k):
            calls.append((self.name, tuple(d.shape), tuple(k.shape), torch.is_autocast_enabled("cpu"),
                          bool(((d == 1) | (d == -1)).all())))
            return model(d, k)

    seconds = autotune.time_forwards({"fp32": Recording("fp32"), "bf16": Recording("bf16")}, 37, repeats=2)
    assert set(seconds) == {"fp32", "bf16"} and all(s >= 0 for s in seconds.values())
    assert [c[0] for c in calls] == ["fp32", "bf16", "bf16", "fp32", "fp32", "bf16"]
    assert all(c[1:3] == ((37, 256), (37, 4)) and c[4] for c in calls)
    assert all(c[3] == (c[0] == "bf16") for c in calls)


def test_explicit_dtype_is_kept(home, monkeypatch):
    monkeypatch.setattr(autotune, "measure", lambda model: pytest.fail("must not measure"))
    assert Enhancer("orb", weights=None, device="cpu", dtype="bf16").dtype == "bf16"
    with pytest.raises(ValueError, match="dtype must be"):
        Enhancer("orb", weights=None, device="cpu", dtype="fp16")
    with pytest.raises(ValueError, match="int8.*compile"):
        Enhancer("orb", weights=None, device="cpu", dtype="int8", compile=True)
