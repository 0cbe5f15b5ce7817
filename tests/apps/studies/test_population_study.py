"""``rsv population``: one scan per neck of a folder, the table per neck and stratum, resume."""

from __future__ import annotations

import json
import shutil

import pytest

from rsv_drake.apps.studies.population import neck_row, necks, summarize, table_md
from rsv_drake.cli import main
from rsv_drake.errors import RsvError
from rsv_drake.phantom.definition import phantom_dir


def _report(volume, truth, lobes, truth_lobes):
    return {
        "volume_ml": volume,
        "ground_truth_ml": truth,
        "error_percent": 100.0 * (volume / truth - 1.0),
        "lobes": [{"side": s, "volume_ml": v + 1.0, "midline_ml": v} for s, v in lobes.items()],
        "ground_truth_lobes_ml": truth_lobes,
        "ends_found": [2, 2],
        "real_time_factor": 0.5,
    }


def test_rows_errors_per_lobe_and_strata():
    a = neck_row(
        "a",
        ["superficial"],
        _report(9.9, 10.0, {"right": 4.8, "left": 5.1}, {"right": 5.0, "left": 5.0}),
    )
    assert a["error_percent"] == pytest.approx(-1.0)
    assert a["lobes"]["right"]["error_percent"] == pytest.approx(-4.0)  # own side vs its truth
    assert a["lobes"]["left"]["error_percent"] == pytest.approx(2.0)
    b = neck_row(
        "b",
        ["thick_fat", "superficial"],
        _report(20.6, 20.0, {"right": 10.3, "left": 10.3}, {"right": 10.0, "left": 10.0}),
    )
    c = neck_row("c", ["thick_fat"], {"seed": 0, "error": "no lobe found"})
    s = summarize([a, b, c])
    assert s["necks"] == 3 and s["failed"] == ["c"]
    assert s["max_abs_error_percent"] == pytest.approx(3.0)
    assert s["mean_abs_error_percent"] == pytest.approx(2.0)
    assert s["max_abs_lobe_error_percent"] == pytest.approx(4.0)
    assert s["strata"]["superficial"]["necks"] == 2
    assert s["strata"]["thick_fat"]["max_abs_error_percent"] == pytest.approx(3.0)
    md = table_md([a, b, c])
    assert "| a | superficial | 10.00 | 9.90 | -1.00 % | 5.00 / 4.80 (-4.00 %)" in md
    assert "| c | thick_fat | FAILED: no lobe found" in md


def test_folder_errors_are_one_line(tmp_path):
    with pytest.raises(RsvError, match="not a folder"):
        necks(tmp_path / "missing")
    with pytest.raises(RsvError, match="no phantom YAML"):
        necks(tmp_path)
    (tmp_path / "n.yaml").write_text("format: rsv-phantom/1\nbase: normal_small\n")
    (tmp_path / "population.json").write_text("{not json")
    with pytest.raises(RsvError, match="population.json is not readable JSON"):
        necks(tmp_path)
    (tmp_path / "population.json").write_text(
        json.dumps({"necks": [{"name": "n", "strata": ["x"]}]})
    )
    assert [(n, s) for n, _, s in necks(tmp_path)] == [("n", ["x"])]


@pytest.mark.slow
def test_one_neck_scanned_stored_and_resumed(tmp_path, capsys):
    folder = tmp_path / "necks"
    folder.mkdir()
    shutil.copy(phantom_dir() / "normal_small.yaml", folder / "small.yaml")
    (folder / "small.yaml").write_text(
        (folder / "small.yaml").read_text().replace("name: normal_small", "name: small")
    )
    out = tmp_path / "out"
    argv = ["population", str(folder), "--scenario-name", "OracleScan", "--out", str(out)]
    fast = ["--scenario-text", "guidance: {speed_m_per_s: 0.01}"]
    assert main([*argv, *fast]) == 0
    first = capsys.readouterr().out
    assert "1 necks" in first and "1 to scan" in first
    row = neck_row("small", [], json.loads((out / "small.json").read_text()))
    # the oracle's figures, within what we claim of it
    assert abs(row["error_percent"]) <= 2.0
    assert all(abs(x["error_percent"]) <= 2.0 for x in row["lobes"].values())
    assert (out / "population.md").read_text().startswith("| neck |")
    assert main([*argv, *fast]) == 0  # resumed: nothing left to scan
    assert "0 to scan" in capsys.readouterr().out
