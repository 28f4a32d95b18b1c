import json

import pytest
import torch

from descpp.api import Enhancer
from descpp.bench import paired_ratio, size_scaling, time_in_turns
from descpp.cli import main


def test_bench_json_schema(tmp_path, capsys):
    out = tmp_path / "b.json"
    assert main(["bench", "--sizes", "16,32", "--block", "mamba-afts", "--block", "transformer",
                 "--dtype", "fp32", "--dtype", "bf16", "--dtype", "int8", "--dtype", "auto",
                 "--repeats", "2", "--warmup", "1",
                 "--json", str(out), "--plot", str(tmp_path / "b.png"), "--markdown",
                 str(tmp_path / "b.md")]) == 0
    res = json.loads(out.read_text())
    assert isinstance(res["device"], str) and res["device"]
    rows = res["results"]
    assert res["auto_dtype"] == Enhancer("orb").dtype  # auto is resolved, not a row of its own
    assert {(r["block"], r["dtype"], r["n"]) for r in rows} == {
        (b, d, n) for b in ("mamba-afts", "transformer", "aft") for d in ("fp32", "bf16", "int8") for n in (16, 32)}
    for r in rows:
        for key in ("block", "preset", "dtype", "n", "median_ms", "min_ms", "params", "ratio_to_aft",
                    "ratio_to_aft_fp32"):
            assert key in r
        assert r["min_ms"] <= r["median_ms"]
    assert set(res["matmul_floor_ms"]) == {"fp32", "bf16"}
    assert set(res["matmul_floor_ms"]["fp32"]) == {"16", "32"}
    assert [p["n_features"] for p in res["pipeline"]] == [1000, 2000]
    # the pipeline runs in the dtype users get (``auto``), not the last one benchmarked
    assert {p["dtype"] for p in res["pipeline"]} == {Enhancer("orb", weights=None).dtype}
    assert (tmp_path / "b.png").stat().st_size > 1000
    assert "| mamba-afts | fp32 |" in (tmp_path / "b.md").read_text()
    assert {(sc["block"], sc["dtype"]) for sc in res["scaling"]} == {(b, d) for b in ("mamba-afts", "transformer", "aft")
                                                                      for d in ("fp32", "bf16", "int8")}
    assert all(sc["from_n"] == 16 and sc["to_n"] == 32 and sc["paired_ratio"] > 0 for sc in res["scaling"])
    assert "N=32 / N=16, mamba-afts int8:" in (tmp_path / "b.md").read_text()
    by_key = {(r["block"], r["dtype"], r["n"]): r for r in rows}
    for r in rows:  # every block's ratio is to the AFT block of the same dtype and size
        assert r["ratio_to_aft"] > 0
        assert by_key[("aft", r["dtype"], r["n"])]["ratio_to_aft"] == 1.0
        assert by_key[("aft", "fp32", r["n"])]["ratio_to_aft_fp32"] == 1.0


def test_blocks_are_timed_in_turns_with_a_rotating_order():
    """Drift of the machine's speed must hit every block alike: each repeat runs every call once,
    and the order rotates so that no call always runs first."""
    log = []
    calls = {name: (lambda name=name: log.append(name)) for name in "abc"}
    times = time_in_turns(calls, torch.device("cpu"), repeats=3, warmup=2)
    assert log[:6] == list("aabbcc")  # warm-up: each call twice, untimed
    assert log[6:] == list("abc" "bca" "cab")
    assert {k: len(v) for k, v in times.items()} == {"a": 3, "b": 3, "c": 3}
    assert all(t >= 0 for v in times.values() for t in v)


def test_a_slower_call_has_a_ratio_above_one():
    """Timed in turns against a reference, a call doing twice the work measures about 2x."""
    import time

    def sleeper(s):
        return lambda: time.sleep(s)

    times = time_in_turns({"ref": sleeper(0.004), "slow": sleeper(0.008), "same": sleeper(0.004)},
                          torch.device("cpu"), repeats=5, warmup=1)
    assert 1.5 < paired_ratio(times["slow"], times["ref"]) < 2.5
    assert 0.7 < paired_ratio(times["same"], times["ref"]) < 1.4
    assert paired_ratio([2.0, 9.0, 4.0], [1.0, 3.0, 4.0]) == 2.0  # the median of the per-turn ratios
    with pytest.raises(ValueError, match="equal"):
        paired_ratio([1.0], [1.0, 2.0])


def test_train_throughput_steps_do_a_batch_of_pairs(monkeypatch):
    """A timed step of 4 pairs runs the objective on 4 pairs (counted, not timed: a ratio of times
    fails on a shared machine), and pairs/s is the batch over the step's seconds."""
    from descpp.train import throughput

    calls = []
    real = throughput.pair_objective

    def counted(model, views, cfg, device, timings=None):
        calls.append(len(views[0][0]))
        return real(model, views, cfg, device, timings)
    monkeypatch.setattr(throughput, "pair_objective", counted)
    res = throughput.train_throughput("orb", n=64, batch=4, repeats=3)
    assert calls == [64] * 4 * (3 + 1)  # a warm-up step, then 3 timed ones
    assert res["pairs_per_s"] == pytest.approx(4 / res["step_s"])


def test_synthetic_views_have_their_correspondences():
    import numpy as np

    from descpp.config import get_config
    from descpp.train.throughput import synthetic_views

    (_, _), (_, _), lab_ab, lab_ba = synthetic_views(get_config("orb"), 50, np.random.default_rng(1))
    assert len(lab_ab.anchors) == 50 and len(lab_ba.anchors) == 50
    assert (lab_ab.pos.sum(1) >= 1).all()


def test_size_scaling_times_both_sizes_in_the_same_turns(monkeypatch):
    """A network doing 8x the work at the larger N on a machine that runs 3x slower in every other
    turn: each turn's ratio is 8, so the paired ratio is 8 whatever the medians of the table say."""
    import descpp.bench as bench

    clock = {"t": 0.0, "turn": 0}
    cost = {}

    def fake_forward(net, dtype, device, d, k):
        def call():
            clock["t"] += cost[len(d)] * (3.0 if clock["turn"] % 2 else 1.0) / 1e3
        return call

    def fake_turns(calls, device, repeats, warmup):
        times = {name: [] for name in calls}
        for clock["turn"] in range(repeats):
            for name, fn in calls.items():
                t0 = clock["t"]
                fn()
                times[name].append((clock["t"] - t0) * 1e3)
        return times

    monkeypatch.setattr(bench, "forward_call", fake_forward)
    monkeypatch.setattr(bench, "time_in_turns", fake_turns)
    cost.update({500: 1.0, 1000: 2.0, 8000: 16.0})
    inputs = {n: (torch.zeros(n, 1), torch.zeros(n, 1)) for n in (500, 8000, 1000)}
    medians = {("net", "fp32", 1000): 2.0, ("net", "fp32", 8000): 48.0}  # 8000 timed on a slow turn
    (sc,) = size_scaling({("net", "fp32"): None}, inputs, medians, "cpu", repeats=5, warmup=0)
    assert (sc["from_n"], sc["to_n"]) == (1000, 8000)   # from N = 1000 where it was timed
    assert sc["ratio"] == pytest.approx(24.0)
    assert sc["paired_ratio"] == pytest.approx(8.0)
