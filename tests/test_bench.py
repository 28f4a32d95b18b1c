import json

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
    assert (tmp_path / "b.png").stat().st_size > 1000
    assert "| mamba-afts | fp32 |" in (tmp_path / "b.md").read_text()
