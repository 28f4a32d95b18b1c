"""Learning curves: validation points, training AP ratios, and lines chained across runs."""
import json

import pytest

from descpp.cli import main
from descpp.train.curves import chain, curve, read_run


def _metrics(path, val_every, steps, rg0, slope):
    """A metrics.jsonl of ``steps`` steps (4 pairs each), validated every ``val_every`` steps."""
    lines = []
    for step in range(steps + 1):
        r = {"step": step, "pairs_seen": 4 * step}
        if step:
            r.update(ap=0.5 + 0.001 * step, ap_orig=0.5)
        if step % val_every == 0:
            g = rg0 + slope * step
            r.update({f"val_rg{t}_{s}": g for t in (3, 5) for s in ("overall", "illumination", "viewpoint")},
                     val_mma5_overall_enh=0.7 + g / 100)
        lines.append(json.dumps(r))
    path.write_text("\n".join(lines) + "\n")
    return path


def test_curve_reads_a_folder_or_a_committed_metrics_file(tmp_path):
    (tmp_path / "run").mkdir()
    _metrics(tmp_path / "run" / "metrics.jsonl", 10, 40, 0.0, 0.1)
    c = curve(read_run(tmp_path / "run"), window=10)
    assert [p["pairs"] for p in c["validation"]] == [0, 40, 80, 120, 160]
    assert c["validation"][-1]["rg5_overall"] == pytest.approx(4.0)
    assert len(c["ap_ratio"]) == 4 and c["ap_ratio"][0]["ratio"] == pytest.approx((5.0 + 0.055) / 5.0)
    same = curve(read_run(_metrics(tmp_path / "a.metrics.jsonl", 10, 40, 0.0, 0.1)), window=10)
    assert same == c
    with pytest.raises(FileNotFoundError, match="no metrics file"):
        read_run(tmp_path / "missing")


def test_chain_puts_continued_runs_on_one_axis_and_drops_the_branches_not_taken(tmp_path):
    a = curve(read_run(_metrics(tmp_path / "a.jsonl", 10, 40, 0.0, 0.1)), window=10)   # 160 pairs
    b = curve(read_run(_metrics(tmp_path / "b.jsonl", 10, 20, 2.0, 0.1)), window=10)   # from a at 80
    c = curve(read_run(_metrics(tmp_path / "c.jsonl", 10, 20, 3.0, 0.1)), window=10)   # from b at 40
    ca, cb, cc = chain([(a, 0), (b, 80), (c, 40)])
    assert [p["pairs"] for p in ca["validation"]] == [0, 40, 80]         # a after 80 pairs: not the line
    assert [p["pairs"] for p in cb["validation"]] == [80, 120]
    assert [p["pairs"] for p in cc["validation"]] == [120, 160, 200]
    assert cc["validation"][0]["rg5_overall"] == pytest.approx(3.0)
    assert all(p["pairs"] <= 120 for p in cb["ap_ratio"])
    with pytest.raises(ValueError, match="past the"):
        chain([(a, 0), (b, 500)])


def test_curves_command_chains_runs_into_one_plot(tmp_path, capsys):
    a = _metrics(tmp_path / "a.jsonl", 10, 40, 0.0, 0.1)
    b = _metrics(tmp_path / "b.jsonl", 10, 20, 2.0, 0.1)
    out = tmp_path / "line.json"
    assert main(["curves", f"first={a}", f"second={b}@80", "--chain", "--window", "10",
                 "--plot", str(tmp_path / "line.png"), "--json", str(out)]) == 0
    runs = json.loads(out.read_text())
    assert [p["pairs"] for p in runs["second"]["validation"]] == [80, 120, 160]
    assert (tmp_path / "line.png").stat().st_size > 10_000
    assert "second: 3 validations; best at 160 pairs" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="needs @PAIRS"):
        main(["curves", f"first={a}", f"second={b}", "--chain"])
