import dataclasses
import json
import os
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from descpp.train.config import TrainConfig
from descpp.train.trainer import Trainer, lr_factor


def _cfg(photo_dir, out, **kw):
    base = dict(preset="orb", data=f"homography:{photo_dir}", out=str(out), batch_size=2,
                pairs_per_epoch=4, epochs=3, warmup_steps=2, crop=160, max_keypoints=96,
                checkpoint_every=1, threads=2)
    base.update(kw)
    return TrainConfig.make(**base)


def test_schedule():
    assert lr_factor(0, 10, 100, 0.01) == pytest.approx(0.1)
    assert lr_factor(9, 10, 100, 0.01) == pytest.approx(1.0)
    assert lr_factor(100, 10, 100, 0.01) == pytest.approx(0.01)
    assert 0.01 < lr_factor(55, 10, 100, 0.01) < 1


def test_resume_continues_bit_for_bit(photo_dir, tmp_path):
    straight = Trainer(_cfg(photo_dir, tmp_path / "a", max_steps=4))
    straight.fit()
    first = Trainer(_cfg(photo_dir, tmp_path / "b", max_steps=2))
    first.fit()
    resumed = Trainer(_cfg(photo_dir, tmp_path / "b", max_steps=4))
    resumed.fit(resume=True)
    assert resumed.step == 4
    for (k, a), (_, b) in zip(straight.model.state_dict().items(), resumed.model.state_dict().items()):
        assert torch.equal(a, b), k
    log = [json.loads(line) for line in (tmp_path / "b" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log] == [1, 2, 3, 4]
    assert all(np.isfinite(r["loss"]) for r in log)


def test_steps_report_their_parts_and_cached_pairs_skip_extraction(photo_dir, tmp_path, monkeypatch):
    """Each step's record splits its time into data, forward, loss, backward and optimiser; the
    second epoch reads the first epoch's pairs from the cache instead of extracting them again
    (counted: a timed comparison fails on a busy machine)."""
    import descpp.data.homography_pairs as pairs

    extracted, real = [], pairs.get_extractor

    def counting(name):
        extractor = real(name)
        return lambda image: extracted.append(1) or extractor(image)

    monkeypatch.setattr(pairs, "get_extractor", counting)
    tr = Trainer(_cfg(photo_dir, tmp_path, epochs=2, resample=False, crop=256, max_keypoints=300))
    records, counts = [], []
    for _ in range(4):
        t0 = time.perf_counter()
        records.append((tr.train_step(), time.perf_counter() - t0))
        counts.append(len(extracted))
    for record, wall in records:
        parts = record["time_s"]
        assert set(parts) == {"data", "forward", "loss", "backward", "optimiser"}
        assert all(v >= 0 for v in parts.values()) and sum(parts.values()) <= wall
        assert parts["forward"] > 0 and parts["backward"] > 0
    assert counts == [4, 8, 8, 8]  # epoch 1: 2 steps x 2 pairs x 2 views; epoch 2: all from the cache


def test_training_reduces_the_loss_on_a_fixed_batch(photo_dir, tmp_path):
    tr = Trainer(_cfg(photo_dir, tmp_path, pairs_per_epoch=2, epochs=30, warmup_steps=1, lr=3e-3))
    losses = []
    for _ in range(12):
        losses.append(tr.train_step()["loss"])
    assert np.mean(losses[-3:]) < np.mean(losses[:3])


def test_best_validation_weights_are_kept(photo_dir, tmp_path):
    from safetensors import safe_open

    from descpp.train.validation import eligible

    tr = Trainer(_cfg(photo_dir, tmp_path, val=str(photo_dir), val_sequences=2, val_invariance=False,
                      epochs=2, lr=3e-3))
    tr.fit()
    log = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    # The learning curve starts at the untrained network, the identity: a candidate that ties raw.
    assert log[0]["step"] == 0 and log[0]["pairs_seen"] == 0
    assert log[0]["val_rg5_overall"] == 0.0 and log[0]["val_mma5_overall_raw"] == log[0]["val_mma5_overall_enh"]
    assert not log[0].get("best")
    vals = [r for r in log if "val_mma5_overall_enh" in r]
    assert len(vals) == 3
    best = None
    for r in vals:  # a step is kept only when it may ship and beats the identity and every earlier kept step
        beats = eligible(r) and r["val_mma5_overall_enh"] > max(r["val_mma5_overall_raw"], best or -1)
        assert bool(r.get("best")) == beats, r
        best = r["val_mma5_overall_enh"] if beats else best
        assert r["val_rg3_overall"] == pytest.approx(100 * (r["val_mma3_overall_enh"] / r["val_mma3_overall_raw"] - 1))
        assert r["val_rg5_illumination"] is not None and r["val_rg5_viewpoint"] is not None  # both halves
    if best is None:
        assert not (tmp_path / "best.safetensors").exists()
    else:
        with safe_open(str(tmp_path / "best.safetensors"), framework="pt") as f:
            meta = f.metadata()
        assert float(meta["val_mma5_overall_enh"]) == pytest.approx(best, abs=1e-6)
        assert int(meta["steps"]) == [r["step"] for r in log if r.get("best")][-1]
    resumed = Trainer(_cfg(photo_dir, tmp_path, val=str(photo_dir), val_sequences=2, epochs=2))
    resumed.load_checkpoint(tmp_path / "checkpoint.safetensors")
    assert resumed.best_val == (None if best is None else pytest.approx(best))


def test_selection_never_ships_what_does_not_beat_the_identity(photo_dir, tmp_path):
    from descpp import load_model, save_weights
    from descpp.train.selection import select, table

    run = tmp_path / "run"
    (run / "snapshots").mkdir(parents=True)
    identity = load_model("orb", dropout=0.0)
    save_weights(identity, run / "snapshots" / "step_000010.safetensors")
    noisy = load_model("orb", dropout=0.0)
    with torch.no_grad():
        for p in noisy.parameters():
            p.add_(0.2 * torch.randn_like(p))
    save_weights(noisy, run / "snapshots" / "step_000020.safetensors")
    (run / "selected.safetensors").write_bytes(b"stale")
    textures = tmp_path / "textures"  # the second invariance folder: two of the photos
    textures.mkdir()
    for p in sorted(photo_dir.glob("*.png"))[:2]:
        (textures / p.name).write_bytes(p.read_bytes())
    cfg = TrainConfig.make(preset="orb", val=str(photo_dir), seed=0, val_invariance_images=str(textures))
    result = select(run, cfg, progress=False)
    assert [r["step"] for r in result["records"]] == [10, 20]
    first, second = result["records"]
    assert first["val_mma5_overall_enh"] == first["val_mma5_overall_raw"]
    assert all(d == 0.0 for d in first["val_inv_delta3"]) and len(first["val_inv_delta3"]) == 12
    assert all(d == 0.0 for d in first["val_inv_images_delta3"]) and len(first["val_inv_images_delta3"]) == 12
    assert second["val_inv_worst3"] < -0.01 and not second["val_eligible"]  # random weights break matching
    assert second["val_inv_images_worst3"] < -0.01 and second["val_invariance_images"] == str(textures)
    assert result["selected"] is None and not (run / "selected.safetensors").exists()
    assert "identity (raw)" in table(result) and "step_000020" in table(result)
    assert "second folder" in table(result)
    lines = (run / "selection" / "results.jsonl").read_text().splitlines()
    select(run, cfg, progress=False)  # a second call reads the stored results
    assert (run / "selection" / "results.jsonl").read_text().splitlines() == lines


def test_boolean_options_can_be_switched_off_from_the_command_line(tmp_path):
    from descpp.cli import build_parser

    args = build_parser().parse_args(["train", "--data", "homography:x", "--no-val-invariance", "--resample"])
    assert args.val_invariance is False and args.resample is True
    assert build_parser().parse_args(["train", "--data", "x"]).val_invariance is None  # the YAML's value stands


def test_select_takes_a_second_invariance_folder(monkeypatch, tmp_path):
    from descpp.cli import main
    from descpp.train import selection

    seen = {}

    def fake_select(run, cfg, files, every, progress):
        seen.update(cfg=cfg, progress=progress)
        return {"records": [], "selected": None, "identity": 0.5, "select_on": "val_mma5_overall_enh"}
    monkeypatch.setattr(selection, "select", fake_select)
    assert main(["select", str(tmp_path), "--val", "photos", "--invariance-images", "textures", "--json"]) == 0
    assert seen["cfg"].val_invariance_images == "textures" and seen["progress"] is False


def test_every_training_option_has_help_with_its_default(capsys):
    from descpp.cli import build_parser

    with pytest.raises(SystemExit):
        build_parser().parse_args(["train", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for f in dataclasses.fields(TrainConfig):
        assert f.metadata.get("help"), f.name
    assert "--scale-jitter SCALE_JITTER each view's scale inputs times its own factor" in text
    assert "peak learning rate (AdamW) [0.001]" in text and "--no-order-jitter each view's rows" in text


@pytest.mark.parametrize("options", [dict(binary_loss="tanh"), dict(nce_weight=0.5, nce_temperature=0.1),
                                     dict(unmatched_weight=0.5, unmatched_term="excess"),
                                     dict(unmatched_weight=2.0, unmatched_term="mutual")])
def test_loss_variants_train(photo_dir, tmp_path, options):
    tr = Trainer(_cfg(photo_dir, tmp_path, pairs_per_epoch=2, epochs=30, warmup_steps=1, lr=3e-3, **options))
    records = [tr.train_step() for _ in range(10)]
    assert all(np.isfinite(r["loss"]) for r in records)
    if options.get("binary_loss") == "tanh":  # the step-0 tanh output already carries a gradient signal
        assert records[-1]["ap"] != records[0]["ap"]
    elif "unmatched_term" in options:  # a hinge against raw: never negative, and some rows cross it
        assert all(r["unmatched"] >= 0 for r in records) and any(r["unmatched"] > 0 for r in records)
    else:
        assert records[0]["nce"] > 0
    assert np.mean([r["loss"] for r in records[-3:]]) < np.mean([r["loss"] for r in records[:3]])


def test_identity_fraction_pairs_have_no_geometric_change(photo_dir):
    from descpp.data.homography_pairs import HomographyPairs, PairOptions

    ds = HomographyPairs(photo_dir, PairOptions(crop=128, max_keypoints=64, identity_fraction=1.0), seed=1)
    assert all(np.array_equal(ds.get(i).H, np.eye(3)) for i in range(3))
    ds = HomographyPairs(photo_dir, PairOptions(crop=128, max_keypoints=64, identity_fraction=0.0), seed=1)
    assert not any(np.array_equal(ds.get(i).H, np.eye(3)) for i in range(3))


def test_yaml_config_and_unknown_options(tmp_path):
    (tmp_path / "c.yaml").write_text("preset: sift\nbatch_size: 4\n")
    cfg = TrainConfig.from_yaml(tmp_path / "c.yaml", lr=0.01)
    assert (cfg.preset, cfg.batch_size, cfg.lr, cfg.warmup_steps) == ("sift", 4, 0.01, 500)
    with pytest.raises(ValueError, match="unknown training option"):
        TrainConfig.make(learning_rate=1)
    with pytest.raises(ValueError, match="binary_loss"):
        TrainConfig.make(binary_loss="soft")
    with pytest.raises(ValueError, match="identity_fraction"):
        TrainConfig.make(identity_fraction=1.5)
    with pytest.raises(ValueError, match="nce_temperature"):
        TrainConfig.make(nce_temperature=0)
    with pytest.raises(ValueError, match="unmatched_term must be one of margin, excess, mutual"):
        TrainConfig.make(unmatched_term="relative")
    with pytest.raises(ValueError, match="loss_bins"):
        TrainConfig.make(loss_bins=0)
    with pytest.raises(ValueError, match="grad_clip"):
        TrainConfig.make(grad_clip=0)


def test_training_can_start_from_given_weights(photo_dir, tmp_path):
    from descpp import load_model, save_weights

    start = load_model("orb", dropout=0.0)
    with torch.no_grad():
        for p in start.parameters():
            p.add_(0.01 * torch.randn_like(p))
    save_weights(start, tmp_path / "start.safetensors")
    tr = Trainer(_cfg(photo_dir, tmp_path / "run", init=str(tmp_path / "start.safetensors"), dropout=0.0))
    for (k, a), (_, b) in zip(start.state_dict().items(), tr.model.state_dict().items()):
        assert torch.equal(a, b), k


def test_gradient_clipping_bounds_the_update(photo_dir, tmp_path):
    """The step logs the gradient norm before clipping and applies a gradient of norm grad_clip."""
    tr = Trainer(_cfg(photo_dir, tmp_path, grad_clip=1e-6, warmup_steps=1))
    record = tr.train_step()
    applied = torch.sqrt(sum((p.grad.double() ** 2).sum() for p in tr.model.parameters() if p.grad is not None))
    assert record["grad_norm"] > 1e-4
    assert float(applied) == pytest.approx(1e-6, rel=1e-3)


def _free_port() -> int:
    """A TCP port free now, so that two test runs on one machine do not share the rendezvous port."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.mark.slow
def test_two_process_data_parallel_keeps_replicas_identical(photo_dir, tmp_path):
    env = dict(os.environ, OMP_NUM_THREADS="1", NUMBA_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port",
           str(_free_port()), "-m", "descpp.cli", "train", "--preset", "orb", "--data", f"homography:{photo_dir}",
           "--out", str(tmp_path), "--batch-size", "4", "--pairs-per-epoch", "8", "--epochs", "1",
           "--max-steps", "2", "--crop", "160", "--max-keypoints", "96", "--warmup-steps", "1",
           "--threads", "1"]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    log = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert log[-1]["replicas_identical"] is True
    assert [r["step"] for r in log[:-1]] == [1, 2]


@pytest.mark.parametrize("preset", ["orb", "sift"])
def test_shipped_training_configs_parse(preset):
    from pathlib import Path

    cfg = TrainConfig.from_yaml(Path(__file__).resolve().parents[1] / "configs" / f"{preset}_cpu.yaml")
    assert cfg.preset == preset and cfg.identity_fraction == 0.5 and cfg.boost_weight == 1.0


def test_invariance_campaign_config_parses():
    from pathlib import Path

    from descpp import load_model

    root = Path(__file__).resolve().parents[1]
    cfg = TrainConfig.from_yaml(root / "configs" / "orb_invariant.yaml")
    assert (cfg.warp, cfg.max_rotation_deg, cfg.max_zoom, cfg.max_tilt_deg) == ("orbit", 180, 2.0, 70)
    assert cfg.clean_reference is True and cfg.bf16 == "auto"
    # the campaign starts from the ORB file shipped before it, kept in the repository (not "default",
    # which is whatever ships now)
    assert cfg.init == "campaign/orb_invariant/start.safetensors"
    assert load_model("orb", weights=root / cfg.init).config.preset == "orb"


def test_bf16_auto_autocasts_only_where_the_cpu_multiplies_bf16(monkeypatch):
    import torch

    from descpp import autotune

    cpu, cuda = torch.device("cpu"), torch.device("cuda")
    monkeypatch.setattr(autotune, "native_bf16", lambda: False)
    assert not TrainConfig(bf16="auto").autocast_bf16(cpu) and TrainConfig(bf16="auto").autocast_bf16(cuda)
    assert TrainConfig(bf16=True).autocast_bf16(cpu) and not TrainConfig(bf16=False).autocast_bf16(cuda)
    monkeypatch.setattr(autotune, "native_bf16", lambda: True)
    assert TrainConfig(bf16="auto").autocast_bf16(cpu)
    with pytest.raises(ValueError, match="bf16 must be"):
        TrainConfig(bf16="yes")


@pytest.mark.parametrize("preset", ["orb", "sift"])
def test_geometry_jitter_is_a_similarity_of_the_keypoint_frame(preset):
    """Relative geometry survives the jitter (distance ratios, orientation differences, scale ratios)
    and orientations stay in the extractor's range; the absolute values change."""
    from descpp.config import get_config
    from descpp.inputs import jitter_geometry, prepare_inputs

    from .conftest import random_features

    cfg = get_config(preset)
    _, geo, _ = prepare_inputs(cfg, random_features(200, preset))
    if preset == "orb":
        geo[:, 3] = np.mod(geo[:, 3], 2 * np.pi)
    out = jitter_geometry(geo, cfg, np.random.default_rng(5))
    d0 = np.linalg.norm(geo[1:, :2] - geo[:1, :2], axis=1)
    d1 = np.linalg.norm(out[1:, :2] - out[:1, :2], axis=1)
    s = d1[0] / d0[0]
    np.testing.assert_allclose(d1, s * d0, rtol=1e-4)
    np.testing.assert_allclose(out[:, 2], s * geo[:, 2], rtol=1e-4)
    turn = np.mod(out[:, 3] - geo[:, 3], 2 * np.pi)
    np.testing.assert_allclose(np.minimum(turn - turn[0], 2 * np.pi - (turn - turn[0])), 0, atol=1e-4)
    low = 0.0 if preset == "orb" else -np.pi
    assert (out[:, 3] >= low).all() and (out[:, 3] < low + 2 * np.pi + 1e-6).all()
    assert not np.allclose(out, geo)
    np.testing.assert_array_equal(out, jitter_geometry(geo, cfg, np.random.default_rng(5)))


def _first_pair_views(photo_dir, tmp_path, cfg, **jitter):
    """``pair_inputs`` of the first training pair of ``_cfg``'s data, plain and with ``jitter``."""
    from descpp.train.objective import pair_inputs
    from descpp.train.trainer import make_dataset

    dataset, _ = make_dataset(_cfg(photo_dir, tmp_path), tmp_path / "cache")
    pair = dataset.get(0)
    return pair_inputs(pair, cfg), pair_inputs(pair, cfg, **jitter)


def _assert_log_uniform_span(factors, max_factor):
    """Factors drawn log-uniformly in [1/max_factor, max_factor] reach well into both halves."""
    assert 1 / max_factor - 1e-6 <= min(factors) < 0.8 and 1.25 < max(factors) <= max_factor + 1e-6


@pytest.mark.parametrize("preset", ["orb", "sift"])
def test_scale_jitter_moves_each_views_scales_by_one_factor(preset, photo_dir, tmp_path):
    """Within a view the scale ratios and every other column stay; the factor lies in the range,
    the two views of a pair get their own, the local frame is left alone, bad ranges refused."""
    from descpp.config import get_config
    from descpp.inputs import jitter_scale, prepare_inputs
    from descpp.train.config import TrainConfig

    from .conftest import random_features

    cfg = get_config(preset)
    j = cfg.geometry.index("scale")
    _, geo, _ = prepare_inputs(cfg, random_features(200, preset))
    factors = []
    for seed in range(40):
        out = jitter_scale(geo, cfg, np.random.default_rng(seed), 2.0)
        f = out[:, j] / geo[:, j]
        np.testing.assert_allclose(f, f[0], rtol=1e-5)
        np.testing.assert_array_equal(np.delete(out, j, axis=1), np.delete(geo, j, axis=1))
        factors.append(f[0])
    _assert_log_uniform_span(factors, 2.0)
    np.testing.assert_array_equal(jitter_scale(geo, cfg, np.random.default_rng(3), 1.0), geo)
    local = dataclasses.replace(cfg, geometry_frame="local")
    np.testing.assert_array_equal(jitter_scale(geo, local, np.random.default_rng(3), 2.0), geo)
    with pytest.raises(ValueError, match="max_factor"):
        jitter_scale(geo, cfg, np.random.default_rng(0), 0.5)
    with pytest.raises(ValueError, match="scale_jitter"):
        TrainConfig(scale_jitter=0.9)

    if preset == "orb":
        plain, moved = _first_pair_views(photo_dir, tmp_path, cfg, scale_rng=np.random.default_rng(8), max_scale=2.0)
        fa, fb = (float(m[1][0, j] / p[1][0, j]) for p, m in ((plain[0], moved[0]), (plain[1], moved[1])))
        assert fa != pytest.approx(fb) and all(0.5 <= f <= 2.0 for f in (fa, fb))
        assert torch.equal(plain[0][0], moved[0][0]) and torch.equal(plain[2].pos, moved[2].pos)


def test_zoom_jitter_scales_positions_and_scales_by_one_factor(photo_dir, tmp_path):
    """Positions (about the image centre) and scales move by one factor per view, orientations
    stay; the two views of a pair get their own factor."""
    from descpp.config import get_config
    from descpp.inputs import jitter_zoom, prepare_inputs
    from descpp.train.config import TrainConfig

    from .conftest import random_features

    cfg = get_config("orb")
    _, geo, _ = prepare_inputs(cfg, random_features(200, "orb"))
    factors = []
    for seed in range(40):
        out = jitter_zoom(geo, cfg, np.random.default_rng(seed), 2.0)
        f = out[:, :3] / geo[:, :3]
        np.testing.assert_allclose(f, f[0, 0], rtol=1e-5)
        np.testing.assert_array_equal(out[:, 3], geo[:, 3])
        factors.append(f[0, 0])
    _assert_log_uniform_span(factors, 2.0)
    local = dataclasses.replace(cfg, geometry_frame="local")
    np.testing.assert_array_equal(jitter_zoom(geo, local, np.random.default_rng(3), 2.0), geo)
    with pytest.raises(ValueError, match="max_factor"):
        jitter_zoom(geo, cfg, np.random.default_rng(0), 0.9)
    with pytest.raises(ValueError, match="zoom_jitter"):
        TrainConfig(zoom_jitter=0.0)

    plain, moved = _first_pair_views(photo_dir, tmp_path, cfg, zoom_rng=np.random.default_rng(8), max_zoom=2.0)
    fa, fb = (float(m[1][0, 2] / p[1][0, 2]) for p, m in ((plain[0], moved[0]), (plain[1], moved[1])))
    assert fa != pytest.approx(fb)
    np.testing.assert_allclose(moved[0][1][:, :2].numpy(), fa * plain[0][1][:, :2].numpy(), rtol=1e-5)


def test_jittered_zorder_reorders_rows_and_the_labels_follow_them(photo_dir, tmp_path):
    """Order jitter permutes each view's rows (another order than Z-order) and nothing else: the
    same keypoints with the same descriptors and geometry, and the labels pair up the same
    keypoints of the two views as without it."""
    from descpp.config import get_config
    from descpp.inputs import jittered_zorder, prepare_inputs, reorder_rows
    from descpp.train.objective import pair_inputs
    from descpp.train.trainer import make_dataset

    from .conftest import random_features

    feats = random_features(300, "orb")
    order = jittered_zorder(feats["keypoints"], np.random.default_rng(1))
    assert sorted(order.tolist()) == list(range(300))
    desc, geo, perm = prepare_inputs(get_config("orb"), feats)
    assert not np.array_equal(order, perm)
    d2, g2 = reorder_rows(desc, geo, perm, order)
    inv = np.argsort(perm)
    np.testing.assert_array_equal(d2, desc[inv][order])
    np.testing.assert_array_equal(g2, geo[inv][order])
    assert len(jittered_zorder(np.zeros((0, 2)), np.random.default_rng(0))) == 0

    dataset, _ = make_dataset(_cfg(photo_dir, tmp_path), tmp_path / "cache")
    pair = dataset.get(0)
    plain = pair_inputs(pair, get_config("orb"))
    moved = pair_inputs(pair, get_config("orb"), order_rng=np.random.default_rng(3))

    def matched(views):  # {(raw bits of the anchor, raw bits of each positive)} of direction a -> b
        (da, _), (db, _), lab, _ = views
        return {(tuple(da[a].tolist()), tuple(db[j].tolist()))
                for a, row in zip(lab.anchors.tolist(), lab.pos) for j in row.nonzero().flatten().tolist()}
    assert len(matched(plain)) > 0 and matched(moved) == matched(plain)
    assert not torch.equal(moved[0][0], plain[0][0])  # the rows did move


def test_shared_roll_turns_both_views_alike_and_leaves_the_labels(photo_dir, tmp_path):
    """``roll_rng`` rolls both views' geometry by one angle (each view's rows as before, labels the
    same): the pair as a rolled camera sees it."""
    from descpp.config import get_config
    from descpp.inputs import roll_geometry

    cfg = get_config("orb")
    plain, rolled = _first_pair_views(photo_dir, tmp_path, cfg, roll_rng=np.random.default_rng(4))
    theta = np.random.default_rng(4).uniform(-np.pi, np.pi)
    for (d0, g0), (d1, g1) in ((plain[0], rolled[0]), (plain[1], rolled[1])):
        assert torch.equal(d0, d1)
        np.testing.assert_allclose(g1.numpy(), roll_geometry(g0.numpy(), cfg, theta), atol=1e-5)
    assert torch.equal(plain[2].pos, rolled[2].pos) and torch.equal(plain[3].anchors, rolled[3].anchors)


@pytest.mark.parametrize("jitter", [{"geometry_jitter": True}, {"order_jitter": True}, {"shared_roll": True},
                                    {"scale_jitter": 2.0}, {"zoom_jitter": 2.0}], ids=lambda j: next(iter(j)))
def test_training_with_jitter_resumes_bit_for_bit(photo_dir, tmp_path, jitter):
    straight = Trainer(_cfg(photo_dir, tmp_path / "a", max_steps=3, **jitter))
    straight.fit()
    first = Trainer(_cfg(photo_dir, tmp_path / "b", max_steps=2, **jitter))
    first.fit()
    resumed = Trainer(_cfg(photo_dir, tmp_path / "b", max_steps=3, **jitter))
    resumed.fit(resume=True)
    for (k, a), (_, b) in zip(straight.model.state_dict().items(), resumed.model.state_dict().items()):
        assert torch.equal(a, b), k
    plain = Trainer(_cfg(photo_dir, tmp_path / "c", max_steps=3))
    plain.fit()
    assert any(not torch.equal(a, b) for a, b in zip(plain.model.state_dict().values(),
                                                     straight.model.state_dict().values()))


def test_blind_geometry_starts_from_weights_that_saw_it_and_is_saved(photo_dir, tmp_path):
    """A run may blind columns its init read; the weights it writes carry the blinding, so an
    Enhancer of that file feeds the same zeros (and the state dict keeps the authors' keys)."""
    from descpp import load_model, save_weights

    start = load_model("orb", dropout=0.0)
    with torch.no_grad():
        for p in start.parameters():
            p.add_(0.01 * torch.randn_like(p))
    save_weights(start, tmp_path / "start.safetensors")
    tr = Trainer(_cfg(photo_dir, tmp_path / "run", init=str(tmp_path / "start.safetensors"), dropout=0.0,
                      blind_geometry="x,y,orientation", max_steps=1))
    assert tr.model.config.blind_geometry == ("x", "y", "orientation")
    assert set(tr.model.state_dict()) == set(start.state_dict())
    tr.fit()
    saved = load_model("orb", tmp_path / "run" / "model.safetensors")
    assert saved.config.blind_geometry == ("x", "y", "orientation")
    d, k = torch.randn(50, 256).sign(), torch.rand(50, 4) - 0.5
    moved = k.clone()
    moved[:, [0, 1, 3]] = torch.rand(50, 3) - 0.5   # positions and orientations change, scales stay
    with torch.no_grad():
        assert torch.equal(saved(d, k), saved(d, moved))
        moved[:, 2] += 0.3
        assert not torch.allclose(saved(d, k), saved(d, moved))   # the scale is still read
    with pytest.raises(ValueError, match="blind_geometry"):
        load_model("orb", blind_geometry=("z",))


def test_a_run_in_the_local_frame_saves_it_and_its_file_refuses_export(photo_dir, tmp_path):
    from descpp import load_model
    from descpp.export import export_torchscript

    tr = Trainer(_cfg(photo_dir, tmp_path / "run", geometry_frame="local", max_steps=1))
    assert tr.model.config.geometry_frame == "local"
    tr.fit()
    saved = load_model("orb", tmp_path / "run" / "model.safetensors")
    assert saved.config.geometry_frame == "local"
    with pytest.raises(ValueError, match="local-frame"):
        export_torchscript(saved, tmp_path / "m.pt")


def test_a_roll_ensemble_run_trains_the_mean_and_its_file_runs_as_one(photo_dir, tmp_path):
    """--roll-ensemble K trains the mean over K rolls (the loss sees RollEnsemble's output), stores K
    with the weights so an Enhancer of the file runs the ensemble unasked (and can be told
    otherwise), and the C++ export holds the K rolls, so the exported graph keeps its invariance."""
    from descpp import Enhancer, load_model
    from descpp.export import export_torchscript, load_torchscript
    from descpp.inputs import generated_inputs, roll_geometry
    from descpp.roll_ensemble import with_roll_ensemble
    from descpp.train.objective import pair_inputs, pair_objective

    tr = Trainer(_cfg(photo_dir, tmp_path / "run", roll_ensemble=4, max_steps=1, dropout=0.0))
    assert tr.model.config.roll_ensemble == 4
    views = pair_inputs(tr.dataset.get(0), tr.model.config)
    (da, ga), (db, gb), lab_ab, lab_ba = views
    quarter = ((da, torch.from_numpy(roll_geometry(ga.numpy(), tr.model.config, np.pi / 2))),
               (db, torch.from_numpy(roll_geometry(gb.numpy(), tr.model.config, np.pi / 2))), lab_ab, lab_ba)
    tr.model.eval()
    with torch.no_grad():
        loss, _ = pair_objective(tr.model, views, tr.cfg, tr.device)
        turned, _ = pair_objective(tr.model, quarter, tr.cfg, tr.device)
    assert float(loss) == pytest.approx(float(turned), rel=1e-4)  # the ensemble's loss ignores a quarter roll
    tr.model.train()
    tr.fit()
    path = tmp_path / "run" / "model.safetensors"
    assert load_model("orb", path).config.roll_ensemble == 4
    assert Enhancer("orb", weights=path, device="cpu", dtype="fp32").config.roll_ensemble == 4
    assert Enhancer("orb", weights=path, device="cpu", dtype="fp32", roll_ensemble=1).config.roll_ensemble == 1
    trained = load_model("orb", path).eval()
    exported = load_torchscript(export_torchscript(trained, tmp_path / "m.pt"))
    d, g = generated_inputs(trained.config, 300, seed=3)
    with torch.no_grad():
        ref = with_roll_ensemble(trained, trained.config)(d, g)
        out = exported(d, g)
        turned = exported(d, roll_geometry(g, trained.config, np.pi / 2))
    assert ((out >= 0) == (ref >= 0)).float().mean() > 0.999  # the exported graph is the ensemble
    assert not torch.equal(out, trained(d, g))                 # ... not the single network
    torch.testing.assert_close(turned, out, atol=1e-4, rtol=0)  # a quarter roll permutes its terms


def _trainer_off_the_identity(photo_dir, out, noise: float, **kw):
    """A one-step, dropout-free Trainer whose parameters are moved off the identity start by Gaussian
    noise of this scale (the identity ignores the geometry altogether, so no term on it could move)."""
    tr = Trainer(_cfg(photo_dir, out, max_steps=1, dropout=0.0, **kw))
    with torch.no_grad():
        for p in tr.model.parameters():
            p.add_(noise * torch.randn_like(p))
    return tr


def test_the_roll_term_is_how_far_the_output_moves_with_the_frame(photo_dir, tmp_path):
    """--roll-weight W adds W times the summed output change under a random roll of one view's
    frame: positive for a network that reads positions, zero for one blind to them and to the
    orientation (a roll changes nothing it sees); a run logs it."""
    from descpp.train.loss import soft_output_change
    from descpp.train.objective import pair_inputs, pair_objective

    a = torch.tensor([[1.0, -1.0, 1.0, -1.0]])
    assert float(soft_output_change(a, a, True)) == 0.0 and float(soft_output_change(a, -a, True)) == 1.0
    u = torch.nn.functional.normalize(torch.ones(1, 4), dim=-1)
    assert float(soft_output_change(u, -u, False)) == pytest.approx(1.0)

    def term(**kw):
        tr = _trainer_off_the_identity(photo_dir, tmp_path / "run", 0.05, roll_weight=2.0, **kw)
        views = pair_inputs(tr.dataset.get(0), tr.model.config)
        tr.model.eval()
        with torch.no_grad():
            loss, stats = pair_objective(tr.model, views, tr.cfg, tr.device)
            off, stats_off = pair_objective(tr.model, views, dataclasses.replace(tr.cfg, roll_weight=0.0), tr.device)
        assert stats_off["roll"] == 0.0
        assert float(loss) == pytest.approx(float(off) + 2.0 * stats["roll"], rel=1e-4, abs=1e-6)
        tr.model.train()
        return tr, stats["roll"]

    tr, roll = term()
    assert roll > 1e-4
    assert term(blind_geometry="x,y,orientation")[1] == pytest.approx(0.0, abs=1e-6)
    tr.fit()
    log = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert any(r.get("roll", 0) > 0 for r in log)


def test_the_roll_terms_zoom_moves_positions_and_scales_too(photo_dir, tmp_path):
    """--roll-zoom Z zooms the roll term's frame about the centre as well (numpy or torch alike): a
    network blind to positions and orientation but not to scale feels it, where a roll alone
    changes nothing it sees; blind to scale as well it feels nothing."""
    from descpp.config import get_config
    from descpp.inputs import prepare_inputs, zoom_geometry
    from descpp.train.config import TrainConfig
    from descpp.train.objective import pair_inputs, pair_objective

    from .conftest import random_features

    cfg = get_config("orb")
    _, geo, _ = prepare_inputs(cfg, random_features(50, "orb"))
    out = zoom_geometry(geo, cfg, 1.5)
    np.testing.assert_allclose(out[:, :3], 1.5 * geo[:, :3], rtol=1e-6)
    np.testing.assert_array_equal(out[:, 3], geo[:, 3])
    np.testing.assert_allclose(zoom_geometry(torch.from_numpy(geo), cfg, 1.5).numpy(), out, rtol=1e-6)
    with pytest.raises(ValueError, match="image-frame"):
        zoom_geometry(geo, dataclasses.replace(cfg, geometry_frame="local"), 1.5)
    with pytest.raises(ValueError, match="roll_weight"):
        TrainConfig(roll_zoom=2.0)

    def term(**kw):
        tr = _trainer_off_the_identity(photo_dir, tmp_path / "run", 0.3, roll_weight=1.0, **kw)
        tr.model.eval()
        with torch.no_grad():
            _, stats = pair_objective(tr.model, pair_inputs(tr.dataset.get(0), tr.model.config), tr.cfg, tr.device)
        return stats["roll"]

    assert term(blind_geometry="x,y,orientation") == pytest.approx(0.0, abs=1e-6)
    assert term(blind_geometry="x,y,orientation", roll_zoom=2.0) > 1e-3
    assert term(blind_geometry="x,y,scale,orientation", roll_zoom=2.0) == pytest.approx(0.0, abs=1e-6)


def test_a_local_context_run_saves_its_radius_and_exports(photo_dir, tmp_path):
    from descpp import load_model
    from descpp.export import export_torchscript

    tr = Trainer(_cfg(photo_dir, tmp_path / "run", context_radius=0.15, max_steps=1))
    assert tr.model.config.context_radius == 0.15
    tr.fit()
    saved = load_model("orb", tmp_path / "run" / "model.safetensors")
    assert saved.config.context_radius == 0.15
    d, k = torch.randn(30, 256).sign(), torch.rand(30, 4)
    path = export_torchscript(saved.eval(), tmp_path / "m.pt")  # the graph carries the local pooling
    with torch.no_grad():
        torch.testing.assert_close(torch.jit.load(str(path))(d, k), saved(d, k), atol=1e-5, rtol=1e-5)
