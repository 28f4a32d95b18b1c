import json

import torch

from descpp.api import Enhancer
from descpp.bench import time_in_turns
from descpp.cli import main


def test_bench_json_schema(tmp_path, capsys):
    out = tmp_path / "b.json"
    assert main(["bench", "--sizes", "16,32", "--block", "mamba-afts", "--block", "transformer",
                 "--dtype", "fp32", "--dtype", "bf16", "--repeats", "2", "--warmup", "1",
                 "--json", str(out), "--plot", str(tmp_path / "b.png"), "--markdown",
                 str(tmp_path / "b.md")]) == 0
    res = json.loads(out.read_text())
    assert isinstance(res["device"], str) and res["device"]
    rows = res["results"]
    assert {(r["block"], r["dtype"], r["n"]) for r in rows} == {
        (b, d, n) for b in ("mamba-afts", "transformer", "aft") for d in ("fp32", "bf16") for n in (16, 32)}
    for r in rows:
        for key in ("block", "preset", "dtype", "n", "median_ms", "min_ms", "params", "ratio_to_aft"):
            assert key in r
        assert r["min_ms"] <= r["median_ms"]
    assert set(res["matmul_floor_ms"]) == {"fp32", "bf16"}
    assert set(res["matmul_floor_ms"]["fp32"]) == {"16", "32"}
    assert [p["n_features"] for p in res["pipeline"]] == [1000, 2000]
    # the pipeline runs in the dtype users get (``auto``), not the last one benchmarked
    assert {p["dtype"] for p in res["pipeline"]} == {Enhancer("orb", weights=None).dtype}
    assert (tmp_path / "b.png").stat().st_size > 1000
    assert "| mamba-afts | fp32 |" in (tmp_path / "b.md").read_text()
    aft = {(r["dtype"], r["n"]): r["ratio_to_aft"] for r in rows if r["block"] == "aft"}
    assert set(aft.values()) == {1.0}  # a paired ratio of the reference with itself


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


def test_train_throughput_reports_pairs_per_second():
    from descpp.train.throughput import train_throughput

    for preset in ("orb", "sift"):
        r = train_throughput(preset, n=64, batch=2, repeats=1)
        assert r["pairs_per_s"] > 0 and r["step_s"] > 0 and r["batch"] == 2


def test_synthetic_views_have_their_correspondences():
    import numpy as np

    from descpp.config import get_config
    from descpp.train.throughput import synthetic_views

    (_, _), (_, _), lab_ab, lab_ba = synthetic_views(get_config("orb"), 50, np.random.default_rng(1))
    assert len(lab_ab.anchors) == 50 and len(lab_ba.anchors) == 50
    assert (lab_ab.pos.sum(1) >= 1).all()
