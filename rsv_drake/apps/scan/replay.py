"""A self-contained Meshcat replay of a scan: the page ``rsv scan --meshcat-html FILE`` writes.

Drake's :class:`~pydrake.geometry.Meshcat` records every transform the station's
MeshcatVisualizer sends while a recording is open (:func:`start_replay`); after the scan the
recording is published as an animation, the probe's recorded path is drawn as a line, and
``Meshcat.StaticHtml()`` gives one HTML page holding the scene, the animation and the viewer's
JavaScript, which opens in a browser without the Meshcat server (and without any network).

Meshcat itself serves on localhost only.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pydrake.geometry import Meshcat, Rgba

from rsv_drake.errors import RsvError

REPLAY_FPS = 20.0  # frames per second of the recorded animation (a 4-minute scan: 4800 frames)
PATH_PREFIX = "/scan/probe_path"
# The replay's camera, from the neck origin (W, m): in front of and above the neck, looking at
# the point between the robot base and the neck so arm and neck both fill the view.
CAMERA_FROM_NECK_W = np.array([0.45, -1.0, 0.65])
TARGET_FROM_NECK_W = np.array([-0.15, 0.0, 0.1])


def start_replay(meshcat: Meshcat, *, live: bool = True, fps: float = REPLAY_FPS) -> None:
    """Open a recording on ``meshcat``; transforms sent from now on join its animation.

    Args:
        live: also update the live view while recording (False saves the per-step traffic when
            nobody watches: only the HTML is wanted).
        fps: frames per second of the animation.
    """
    if not fps > 0:
        raise RsvError(f"replay frames per second must be > 0, got {fps}")
    meshcat.DeleteRecording()
    meshcat.StartRecording(frames_per_second=fps, set_visualizations_while_recording=live)


def draw_probe_path(
    meshcat: Meshcat, p_WP: np.ndarray, *, name: str = "path", rgba: Rgba | None = None
) -> None:
    """Draw a probe path (n, 3) in W (m) as a line under ``/scan/probe_path/<name>``."""
    p = np.asarray(p_WP, float)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 2 or not np.all(np.isfinite(p)):
        raise RsvError(f"a probe path needs (n >= 2, 3) finite points in m, got shape {p.shape}")
    meshcat.SetLine(
        f"{PATH_PREFIX}/{name}", p.T.copy(), line_width=2.0, rgba=rgba or Rgba(0.1, 0.8, 0.2, 1)
    )


def finish_replay(
    meshcat: Meshcat, path: str | Path, *, probe_paths_W=(), neck_W: np.ndarray | None = None
) -> Path:
    """Close the recording, publish it, draw the probe paths and write the static page.

    Args:
        path: the HTML file to write (its folder is made).
        probe_paths_W: (n, 3) arrays of probe positions in W (m), one per lobe, drawn as lines.
        neck_W: the neck frame's origin in W (m): the camera looks at arm and neck from there.

    Returns:
        The path written.
    """
    meshcat.StopRecording()
    meshcat.PublishRecording()
    for i, p in enumerate(probe_paths_W):
        if len(p) >= 2:
            draw_probe_path(meshcat, p, name=f"lobe{i}")
    if neck_W is not None:
        neck = np.asarray(neck_W, float).reshape(3)
        meshcat.SetCameraPose(neck + CAMERA_FROM_NECK_W, neck + TARGET_FROM_NECK_W)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(meshcat.StaticHtml())
    return path


class Replay:
    """The replay page of one scan: :meth:`start` before the run, :meth:`finish` after it."""

    def __init__(self, path: str | Path, *, live: bool = False):
        self.path = Path(path)
        self.live = live

    def start(self, meshcat: Meshcat) -> None:
        start_replay(meshcat, live=self.live)

    def finish(self, meshcat: Meshcat, result) -> Path:
        """Write the page; the recorded probe path of each lobe is drawn (when the scan
        recorded and completed)."""
        from rsv_drake.recording.sweep_log import read_sweep_log

        scenario = result.scenario
        paths_W = []
        if result.stopped is None and scenario.recorder is not None:
            log = read_sweep_log(scenario.recorder.directory)
            paths_W = [
                log.X_WP[(log.pose_lobes == i) & log.pose_recording, :3, 3]
                for i in range(len(scenario.scan.lobes))
            ]
        return finish_replay(
            meshcat, self.path, probe_paths_W=paths_W, neck_W=scenario.X_WN().translation()
        )
