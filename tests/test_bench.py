import json

from descpp.api import Enhancer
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
