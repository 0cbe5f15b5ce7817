import io
import json

from rsv_drake.segmentation.bench import TECHNIQUES, run_bench_segment


def test_bench_reports_latency_keys(tmp_path):
    out = tmp_path / "bench.json"
    log = io.StringIO()
    result = run_bench_segment(
        out,
        threads=1,
        widths=(4,),
        sizes=((32, 32), (32, 16)),
        deployed=(4, (32, 16)),
        budget_s=0.005,
        log=log,
    )
    saved = json.loads(out.read_text())
    assert saved["latency_ms"] == result["latency_ms"] > 0
    assert saved["deployed"]["input_size"] == [32, 16]
    assert [t["technique"] for t in saved["techniques"]] == list(TECHNIQUES)
    assert len(saved["grid"]) == 2 and all(r["median_ms"] > 0 for r in saved["grid"])
    assert "end to end" in log.getvalue()
