"""End-to-end robotic scans of both lobes: QuickNAT (the product's default) from the command
line, and the oracle segmenter in memory (as the studies run it); each within what we claim of
it."""

import json

import pytest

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
    "scenario",
}


@pytest.fixture(scope="module")
def quicknat_scan(tmp_path_factory):
    """``rsv scan --seed 3`` with the shipped weights, both corrections (the defaults)."""
    from rsv_drake.cli import main
    from rsv_drake.segmentation.weights import DEFAULT_WEIGHTS

    if not DEFAULT_WEIGHTS.exists():
        pytest.skip("needs the shipped segmenter weights (rsv train-segmenter --install)")
    out = tmp_path_factory.mktemp("scan") / "quicknat"
    assert (
        main(
            ["scan", "--seed", "3", "--out", str(out), "--dose-gy", "150"]
            + ["--uptake-percent", "50", "--teff-days", "5.5"]
        )
        == 0
    )
    return out, json.loads((out / "report.json").read_text())


@pytest.mark.slow
def test_quicknat_scan_measures_the_thyroid_within_2_percent(quicknat_scan):
    out, r = quicknat_scan
    assert r["completed"] and r["ends_found"] == [2, 2]
    assert r["segmenter"] == "quicknat" and r["corrections"] == "both"
    assert abs(r["error_percent"]) <= 2.0, r["error_percent"]
    for lobe in r["lobes"]:
        truth = r["ground_truth_lobes_ml"][lobe["side"]]
        assert abs(lobe["volume_ml"] / truth - 1) <= 0.03, (lobe, truth)
        assert abs(lobe["midline_ml"] / truth - 1) <= 0.03, (lobe, truth)
    assert sum(lobe["midline_ml"] for lobe in r["lobes"]) == pytest.approx(r["volume_ml"])
    f = r["force_n"]
    assert f["rms_error"] <= 0.3 and f["max"] <= 15.0
    assert r["force_n_max_whole_scan"] <= 15.0
    assert r["activity_mbq"] > 0


@pytest.mark.slow
def test_oracle_scan_measures_the_thyroid_within_1_percent():
    # The studies' oracle scan: in memory, only the image columns the corrections read. The
    # whole thyroid against the phantom's ground truth (one lobe against its own: the
    # image-columns test).
    from rsv_drake.apps.scan.run import run
    from rsv_drake.scenario import load_scenario

    scenario = load_scenario(
        scenario_name="OracleScan",
        data="random_seed: 3\nrecorder: null\ncompounder: {bmode: false}\n"
        "ultrasound: {image_columns: consumed}",
    )
    result = run(scenario)
    assert result.completed and result.ends_found == [2, 2]
    assert abs(result.error_percent) <= 1.0, result.error_percent
    assert result.force_n["rms_error"] <= 0.3


@pytest.mark.slow
def test_quicknat_scan_writes_report_sweeps_and_volumes(quicknat_scan):
    from rsv_drake.scenario import load_scenario

    out, r = quicknat_scan
    assert REPORT_KEYS <= set(r)
    assert [lobe["side"] for lobe in r["lobes"]] == ["right", "left"]
    for lobe in r["lobes"]:
        seq = read_sequence(out / lobe["sweep_file"])
        assert seq.n_frames == lobe["frames"] > 100
        assert "ProbeToReference" in seq.transforms
    union = read_volume(out / "volumes" / "thyroid_union.nrrd")
    assert union.data.any()
    text = (out / "report.md").read_text()
    assert "Thyroid volume" in text and (out / "figures" / "force.png").exists()
    # The scenario actually run is in the report, and loads back to the same scenario.
    again = load_scenario(data=r["scenario"], defaults=None)
    assert again.random_seed == 3 and type(again.segmenter).__name__ == "QuickNat"


@pytest.mark.slow
def test_second_scan_into_the_same_directory_is_refused(quicknat_scan):
    from rsv_drake.cli import main

    out, _ = quicknat_scan
    assert main(["scan", "--segmenter", "oracle", "--out", str(out)]) == 2


@pytest.mark.slow
def test_the_live_compounding_equals_the_offline_reconstruction_of_the_recording(quicknat_scan):
    """The Compounder in the diagram compounded the frames as they came; the recording
    compounded afterwards with the scenario's settings gives the same masks, voxel for voxel."""
    import numpy as np

    from rsv_drake.reconstruction.lobes import compound_lobes, lobe_sweeps
    from rsv_drake.recording.sweep_log import read_sweep_log
    from rsv_drake.scenario import load_scenario

    out, r = quicknat_scan
    s = load_scenario(data=r["scenario"], defaults=None)
    log = read_sweep_log(out / "recording")
    sweeps = lobe_sweeps(log, s.X_WN().GetAsMatrix4(), sides=s.scan.lobes, images=False)
    offline = compound_lobes(
        sweeps,
        s.ultrasound.geometry().image_to_probe_mm,
        spacing_mm=s.compounder.spacing_mm,
        bmode=False,
    )
    for side, mask, ml in zip(s.scan.lobes, offline.masks, offline.lobe_ml, strict=True):
        live = read_volume(out / "volumes" / f"{side}_thyroid.nrrd", frame="N")
        assert np.array_equal(live.data, mask.data)
        assert np.allclose(live.grid.origin_mm, mask.grid.origin_mm, rtol=0, atol=1e-9)
        assert next(lobe for lobe in r["lobes"] if lobe["side"] == side)["volume_ml"] == ml
    assert r["volume_ml"] == offline.volume_ml
