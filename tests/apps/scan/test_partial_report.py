"""A scan the safety supervisor stops writes what it measured before the stop: the stop's facts,
the volumes of the lobes whose recording ended, the force, path and corrections figures, those
lobes' NRRD volumes and the recording (the unseen-necks issue's partial report)."""

import json

import pytest

from rsv_drake.cli import main


@pytest.mark.slow
def test_a_stop_after_the_first_lobe_reports_that_lobe(tmp_path, capsys):
    # A workspace box 22 mm over the neck: the sweep stays inside it, the 30 mm lift-off after
    # the right lobe leaves it, so the supervisor stops the scan between the lobes.
    out = tmp_path / "scan"
    text = "safety: {above_m: 0.022}\nguidance: {speed_m_per_s: 0.01}\ncompounder: {bmode: false}"
    argv = ["scan", "--scenario-name", "OracleScan", "--seed", "3", "--out", str(out)]
    assert main([*argv, "--scenario-text", text]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("rsv scan: error: scan stopped by the safety supervisor at t = ")
    assert "left the workspace box" in err
    stopped = json.loads((out / "stopped.json").read_text())
    assert stopped["cause"].startswith("safety_stop: probe at")
    assert stopped["complete_lobes"] == ["right"] and stopped["ends_found"][0] == 2
    assert stopped["volume_ml"] is None and stopped["error_percent"] is None
    (lobe,) = stopped["lobes"]
    truth = stopped["ground_truth_lobes_ml"]["right"]
    # the oracle's lobe, within what we claim of the oracle
    assert lobe["side"] == "right" and abs(lobe["midline_ml"] / truth - 1) <= 0.01
    assert stopped["force_n"]["rms_error"] <= 0.3
    assert (out / "volumes" / "right_thyroid.nrrd").exists()
    assert not (out / "volumes" / "left_thyroid.nrrd").exists()
    report = (out / "report.md").read_text()
    assert (
        "**Stopped by the safety supervisor**" in report
        and "lobes measured before the stop: right" in report
    )
    for name in ("force.png", "path.png", "corrections.png"):
        assert (out / "figures" / name).stat().st_size > 0
    assert stopped["report"] == "report.md" and (out / "report.html").exists()
    assert (out / "recording").is_dir() and not (out / "report.json").exists()
