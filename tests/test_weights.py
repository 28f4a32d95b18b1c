import pytest
import torch

from descpp import CheckpointError, load_model, save_weights

from .conftest import random_model


def test_safetensors_round_trip_keeps_config(tmp_path):
    m = random_model("orb", block="aft")
    save_weights(m, tmp_path / "w.safetensors")
    back = load_model("orb", weights=tmp_path / "w.safetensors")
    assert back.config.block == "aft" and back.config.num_layers == m.config.num_layers
    for (k, a), (_, b) in zip(m.state_dict().items(), back.state_dict().items()):
        assert torch.equal(a, b), k


def test_mismatched_and_corrupt_files(tmp_path):
    save_weights(load_model("orb"), tmp_path / "orb.safetensors")
    with pytest.raises(CheckpointError, match="preset 'orb', not 'sift'"):
        load_model("sift", weights=tmp_path / "orb.safetensors")
    with pytest.raises(CheckpointError, match="trained with"):
        load_model("orb", weights=tmp_path / "orb.safetensors", block="mamba")
    (tmp_path / "bad.safetensors").write_bytes(b"not a safetensors file at all")
    with pytest.raises(CheckpointError, match="not a readable safetensors"):
        load_model("orb", weights=tmp_path / "bad.safetensors")
    torch.save(load_model("orb").state_dict(), tmp_path / "orb.pt")
    with pytest.raises(CheckpointError, match="shape mismatch"):
        load_model("sift", weights=tmp_path / "orb.pt")
    with pytest.raises(FileNotFoundError):
        load_model("orb", weights=tmp_path / "missing.safetensors")


def test_pickled_objects_are_refused(tmp_path):
    import argparse  # any class outside torch's weights_only allow-list

    torch.save({"x": argparse.Namespace(payload=1)}, tmp_path / "evil.pt")
    with pytest.raises(CheckpointError, match="not a loadable"):
        load_model("orb", weights=tmp_path / "evil.pt")


@pytest.mark.parametrize("preset", ["orb", "sift"])
def test_shipped_weights_load_by_name(preset):
    """The package ships ORB and SIFT weights; "default" loads exactly the stored tensors."""
    from safetensors.torch import load_file

    from descpp import Enhancer
    from descpp.weights import default_weights_path

    path = default_weights_path(preset)
    assert path is not None and path.is_file(), f"no shipped {preset} weights in the package"
    stored = load_file(path)
    m = load_model(preset, weights="default")
    assert m.config.preset == preset and not m.training
    state = m.state_dict()
    for key in ("final_proj.weight", "final_proj.bias"):
        torch.testing.assert_close(state[key], stored[key], rtol=0, atol=0)
    assert not torch.equal(load_model(preset, weights=None).final_proj.weight, m.final_proj.weight)
    enh = Enhancer(preset, device="cpu")
    assert enh.trained
    torch.testing.assert_close(enh.model.final_proj.weight, stored["final_proj.weight"], rtol=0, atol=0)
