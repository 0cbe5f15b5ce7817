import cv2
import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from rsv_drake.errors import RsvError
from rsv_drake.imaging.frame_grabber import (
    FrameGrabberConfig,
    FrameGrabberSource,
    open_capture,
    to_grey_crop,
)


def _write_video(path, n=20, size=(64, 48)):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, size)
    assert writer.isOpened()
    for i in range(n):
        frame = np.zeros((size[1], size[0], 3), np.uint8)
        frame[:, : 2 + 3 * i] = 200
        writer.write(frame)
    writer.release()


def _run(source, clock, *, steps, crop=()):
    cfg = FrameGrabberConfig(source=str(source), crop=list(crop))
    fg = FrameGrabberSource(cfg, clock=clock)
    builder = DiagramBuilder()
    builder.AddSystem(fg)
    sim = Simulator(builder.Build())
    ctx = fg.GetMyContextFromRoot(sim.get_mutable_context())
    times, images = [], []
    for k in range(steps):
        sim.AdvanceTo(k * cfg.period_s + 1e-6)
        times.append(fg.GetOutputPort("us.image_time").Eval(ctx)[0])
        images.append(fg.GetOutputPort("us.image").Eval(ctx).copy())
    return times, images, fg.GetOutputPort("us.dropped_frames").Eval(ctx)[0]


def test_video_file_frames_are_grey_cropped_and_monotonic(tmp_path):
    video = tmp_path / "scan.avi"
    _write_video(video)
    clock = iter(np.arange(100) / 30.0)
    times, images, dropped = _run(video, lambda: next(clock), steps=15, crop=(0, 8, 60, 32))
    assert images[-1].shape == (32, 60) and images[-1].dtype == np.uint8
    assert np.all(np.diff(times) > 0)
    assert dropped == 0
    # The bright band grows by 3 px per frame: frames arrive in order.
    widths = [(img[16] > 100).sum() for img in images]
    assert widths == sorted(widths) and widths[-1] > widths[0]


def test_gaps_in_arrival_count_as_dropped_frames(tmp_path):
    video = tmp_path / "scan.avi"
    _write_video(video)
    arrivals = [0, 1, 2, 5, 6, 7, 8, 9, 10, 11]  # frames 3 and 4 never arrived
    clock = iter(np.array(arrivals) / 30.0)
    _, _, dropped = _run(video, lambda: next(clock), steps=8)
    assert dropped == 2


def test_missing_source_and_bad_crop_are_clear_errors(tmp_path):
    with pytest.raises(RsvError, match="cannot open frame source"):
        open_capture(str(tmp_path / "nothing.avi"))
    with pytest.raises(RsvError, match="does not fit"):
        to_grey_crop(np.zeros((10, 10), np.uint8), [5, 5, 10, 10])
