"""The scan report as one self-contained HTML page."""

import base64

import numpy as np

from rsv_drake.report.scan_report import write_html


def test_html_report_embeds_figures_and_escapes_text(tmp_path):
    import cv2

    png = tmp_path / "figures" / "force.png"
    png.parent.mkdir()
    cv2.imwrite(str(png), np.full((4, 6, 3), 200, np.uint8))
    report = {
        "volume_ml": 29.87,
        "ground_truth_ml": 30.12,
        "error_percent": -0.83,
        "segmenter": "oracle",
        "corrections": "both",
        "seed": 3,
        "lobes": [{"side": "right", "volume_ml": 14.5, "frames": 161, "sweep_file": "s.mha"}],
        "events": [{"t": 1.25, "lobe": 0, "kind": "centering", "case": "y<0 & left"}],
    }
    page = write_html(report, {"Contact force": "figures/force.png"}, tmp_path / "report.html")
    html = page.read_text()
    assert "<b>29.87 ml</b>" in html and "30.12 ml (error -0.83 %)" in html
    assert "<td>161</td>" in html and "<td>1.25</td>" in html
    assert "case: y&lt;0 &amp; left" in html  # the event's fields in words, escaped
    data = html.split("data:image/png;base64,")[1].split("'")[0]
    assert base64.b64decode(data) == png.read_bytes()
    assert "figures/force.png" not in html  # embedded, not linked
