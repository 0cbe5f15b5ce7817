"""The Meshcat replay page: recording, probe path, camera, bad input."""

import base64
import re

import numpy as np
import pytest
from pydrake.geometry import Box, Meshcat, Rgba
from pydrake.math import RigidTransform

from rsv_drake.apps.scan.replay import draw_probe_path, finish_replay, start_replay
from rsv_drake.errors import RsvError


def _commands(html: str) -> bytes:
    """The page's Meshcat commands (base64 msgpack blobs), decoded and joined."""
    blobs = re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html)
    return b"".join(base64.b64decode(b) for b in blobs)


@pytest.fixture(scope="module")
def meshcat():
    return Meshcat()


def test_bad_fps_and_bad_paths_are_refused(meshcat):
    with pytest.raises(RsvError, match="frames per second must be > 0"):
        start_replay(meshcat, fps=0.0)
    with pytest.raises(RsvError, match=r"\(n >= 2, 3\) finite points"):
        draw_probe_path(meshcat, np.zeros((5, 2)))
    with pytest.raises(RsvError, match="finite points"):
        draw_probe_path(meshcat, np.array([[0, 0, 0], [np.nan, 0, 0]]))


def test_recorded_motion_makes_the_page_grow_with_its_frames(meshcat, tmp_path):
    meshcat.Delete()
    meshcat.SetObject("/box", Box(0.1, 0.1, 0.1), Rgba(1, 0, 0, 1))
    sizes = []
    for n in (2, 200):
        start_replay(meshcat, live=False, fps=20.0)
        for k in range(n):  # 20 fps: one frame per transform
            X = RigidTransform([0.001 * k, 0.0, 0.0])
            meshcat.SetTransform("/box", X, time_in_recording=k / 20.0)
        page = finish_replay(
            meshcat,
            tmp_path / f"r{n}" / "replay.html",
            probe_paths_W=[np.c_[np.linspace(0, 0.1, 50), np.zeros((50, 2))], np.zeros((1, 3))],
            neck_W=np.array([0.6, 0.0, 0.2]),
        )
        html = page.read_text()
        commands = _commands(html)
        assert html.startswith("<!DOCTYPE html>") and b"/scan/probe_path/lobe0" in commands
        assert b"/scan/probe_path/lobe1" not in commands  # a path of one point is not drawn
        assert b"animation" in commands and b"/Cameras/default" in commands
        sizes.append(len(commands))
    # 198 more frames of one transform (7 numbers each, encoded) make the page larger.
    assert sizes[1] - sizes[0] > 198 * 7 * 4


def test_rsv_scan_has_the_option_and_refuses_it_on_hardware(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[3]
    env = {"PYTHONPATH": str(root), "PATH": "/usr/bin:/bin"}
    cli = [sys.executable, "-m", "rsv_drake.cli", "scan"]
    r = subprocess.run([*cli, "--help"], capture_output=True, text=True, cwd=root, env=env)
    assert r.returncode == 0 and "--meshcat-html FILE" in r.stdout
    out = tmp_path / "scan"
    r = subprocess.run(
        [*cli, "--hardware", "--lcm-url", "memq://r", "--image-lcm-url", "memq://r"]
        + ["--meshcat-html", str(tmp_path / "r.html"), "--out", str(out)],
        capture_output=True,
        text=True,
        cwd=root,
        env=env,
    )
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0
    assert "replays the simulated station" in r.stderr
    assert not out.exists() and not (tmp_path / "r.html").exists()
