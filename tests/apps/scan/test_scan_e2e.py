"""One short end-to-end robotic scan of both lobes (oracle segmenter), as CI runs it."""

import json

import pytest

from rsv_drake.apps.scan.run import ScanOptions, run_scan
from rsv_drake.reconstruction import read_sequence, read_volume

REPORT_KEYS = {
    "volume_ml",
    "ground_truth_ml",
    "error_percent",
    "lobes",
    "force_n",
    "corrections",
    "segmenter",
    "seed",
    "activity_mbq",
    "events",
    "sim_time_s",
    "wall_time_s",
    "guidance",
    "machine",
    "code",
}


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    out = tmp_path_factory.mktemp("scan") / "run"
    report = run_scan(
        ScanOptions(out_dir=out, segmenter="oracle", seed=3, progress=False, max_sim_time_s=150)
    )
    return out, report


@pytest.mark.slow
def test_scan_completes_both_lobes_with_bounded_force_and_volume(scan):
    out, r = scan
    assert r["completed"] and r["ends_found"] == [2, 2]
    assert abs(r["error_percent"]) < 5.0
    f = r["force_n"]
    assert f["rms_error"] <= 0.3 and f["max"] <= 15.0
    assert r["force_n_max_whole_scan"] <= 15.0


@pytest.mark.slow
def test_scan_writes_report_sweeps_and_volumes(scan):
    out, r = scan
    saved = json.loads((out / "report.json").read_text())
    assert REPORT_KEYS <= set(saved) and saved["activity_mbq"] is None
    assert [lobe["side"] for lobe in saved["lobes"]] == ["right", "left"]
    for lobe in saved["lobes"]:
        seq = read_sequence(out / lobe["sweep_file"])
        assert seq.n_frames == lobe["frames"] > 100
        assert "ProbeToReference" in seq.transforms
    union = read_volume(out / "volumes" / "thyroid_union.nrrd")
    assert union.data.any()
    text = (out / "report.md").read_text()
    assert "Thyroid volume" in text and (out / "figures" / "force.png").exists()


@pytest.mark.slow
def test_second_scan_into_the_same_directory_is_refused(scan):
    from rsv_drake.errors import RsvError

    out, _ = scan
    with pytest.raises(RsvError, match="already holds a scan report"):
        run_scan(ScanOptions(out_dir=out, segmenter="oracle", progress=False))
