"""``rsv scan``'s report page and ``--meshcat-html`` replay open in headless Chromium and draw
something: screenshots with pixel variance, and the replay differs from an empty Meshcat scene.

Chromium runs inside a private network namespace when one is available (it then cannot reach
anything), else with its background networking off; the pages are local files.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

SIZE = (900, 700)


def _namespace() -> bool:
    from rsv_drake.apps.two_process import in_namespace_command

    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return False
    return subprocess.run(in_namespace_command("true"), capture_output=True).returncode == 0


def screenshot(chromium: str, page: Path, png: Path) -> np.ndarray:
    """Render ``page`` headless at SIZE and return the screenshot (BGR uint8)."""
    args = [
        chromium,
        "--headless",
        "--no-sandbox",
        "--hide-scrollbars",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        f"--user-data-dir={png.parent / 'chromium-profile'}",
        f"--window-size={SIZE[0]},{SIZE[1]}",
        "--virtual-time-budget=8000",  # let the page's scripts (WebGL) draw
        f"--screenshot={png}",
        page.resolve().as_uri(),
    ]
    if _namespace():
        from rsv_drake.apps.two_process import in_namespace_command

        args = in_namespace_command(" ".join(f"'{a}'" for a in args))
    r = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert png.exists(), f"chromium wrote no screenshot (exit {r.returncode}): {r.stderr[-800:]}"
    image = cv2.imread(str(png))
    assert image is not None and image.shape[:2] == (SIZE[1], SIZE[0])
    return image


@pytest.mark.slow
def test_a_blank_page_has_no_variance(chromium, tmp_path):
    """The check itself: an empty page renders with zero variance."""
    page = tmp_path / "blank.html"
    page.write_text("<!DOCTYPE html><html><body></body></html>")
    assert screenshot(chromium, page, tmp_path / "blank.png").var() < 1.0


@pytest.mark.slow
def test_scan_report_page_renders(chromium, quick_scan, tmp_path):
    out, report = quick_scan
    page = out / "report.html"
    text = page.read_text()
    assert f"{report['volume_ml']:.2f} ml" in text and text.count("data:image/png;base64,") >= 5
    grey = cv2.cvtColor(screenshot(chromium, page, tmp_path / "report.png"), cv2.COLOR_BGR2GRAY)
    assert grey.var() > 200.0  # text, tables and plots, not a blank page
    assert (grey < 128).mean() > 0.01  # dark ink on at least 1 % of the pixels


@pytest.mark.slow
def test_meshcat_replay_renders_the_scan(chromium, quick_scan, tmp_path):
    from pydrake.geometry import Meshcat

    out, report = quick_scan
    page = Path(report["meshcat_html"])
    assert page == out / "replay.html" and page.stat().st_size > 500_000
    assert json.loads((out / "report.json").read_text())["meshcat_html"] == str(page)
    replay = screenshot(chromium, page, tmp_path / "replay.png")
    assert cv2.cvtColor(replay, cv2.COLOR_BGR2GRAY).var() > 100.0
    empty_page = tmp_path / "empty.html"
    empty = Meshcat()
    empty_page.write_text(empty.StaticHtml())  # the viewer with an empty scene
    del empty
    base = screenshot(chromium, empty_page, tmp_path / "empty.png")
    differs = np.abs(replay.astype(int) - base.astype(int)).max(axis=2) > 30
    assert differs.mean() > 0.05  # robot and neck cover a good part of the view
