"""A frame-grabber "scan" from a video file written by OpenCV: FrameGrabberSource feeds the
Recorder as on hardware (diagram clock); frames come back in order with strictly increasing
times, lost reads count as dropped frames, and the end of the file does not."""

import cv2
import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource

from rsv_drake.imaging.frame_grabber import FrameGrabberConfig, FrameGrabberSource, open_capture
from rsv_drake.recording.recorder import Recorder
from rsv_drake.recording.sweep_log import SweepLogWriter, read_sweep_log

N_FRAMES, FPS = 45, 30.0
LOST = (10, 11, 30)  # reads that fail mid-stream


def write_video(path, n=N_FRAMES, size=(80, 60)):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), FPS, size)
    assert writer.isOpened()
    for i in range(n):
        frame = np.zeros((size[1], size[0], 3), np.uint8)
        frame[:, :, 1] = 5 * i  # the frame index, as grey level / 5 after conversion
        writer.write(frame)
    writer.release()


class LossyCapture:
    """A capture whose reads number LOST fail: the frame is consumed but not delivered."""

    def __init__(self, cap):
        self._cap, self._n = cap, 0

    def read(self):
        ok, frame = self._cap.read()
        i, self._n = self._n, self._n + 1
        return (False, None) if ok and i in LOST else (ok, frame)

    def get(self, prop):
        return self._cap.get(prop)


def scan(video, out_dir, *, lossy):
    cfg = FrameGrabberConfig(source=str(video), crop=[8, 6, 64, 48], period_s=1.0 / FPS)
    cap = open_capture(cfg.source)
    fg = FrameGrabberSource(cfg, capture=LossyCapture(cap) if lossy else cap, clock=None)
    writer = SweepLogWriter(out_dir)
    b = DiagramBuilder()
    b.AddSystem(fg)
    # the recorder polls between the grabber's events (DESIGN.md: offset consumers)
    rec = b.AddSystem(Recorder(writer, record_all_frames=True, frame_period_s=1.0 / FPS))
    b.Connect(fg.GetOutputPort("us.image"), rec.GetInputPort("us.image"))
    b.Connect(fg.GetOutputPort("us.image_time"), rec.GetInputPort("us.image_time"))
    consts = {
        "probe.pose": AbstractValue.Make(RigidTransform()),
        "events": AbstractValue.Make([]),
    }
    for name, value in consts.items():
        b.Connect(b.AddSystem(ConstantValueSource(value)).get_output_port(), rec.GetInputPort(name))
    for name, value in (
        ("iiwa.position_measured", np.zeros(7)),
        ("probe.wrench", np.zeros(6)),
        ("recording", [1.0]),
        ("lobe", [0.0]),
    ):
        b.Connect(
            b.AddSystem(ConstantVectorSource(value)).get_output_port(), rec.GetInputPort(name)
        )
    sim = Simulator(b.Build())
    sim.AdvanceTo(N_FRAMES / FPS + 0.5)  # past the end of the file
    writer.close()
    ctx = fg.GetMyContextFromRoot(sim.get_context())
    return (
        read_sweep_log(out_dir),
        fg.GetOutputPort("us.dropped_frames").Eval(ctx)[0],
        fg.GetOutputPort("us.end_of_stream").Eval(ctx)[0],
    )


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    path = tmp_path_factory.mktemp("fg") / "scan.avi"
    write_video(path)
    return path


def test_file_scan_records_every_frame_in_order(video, tmp_path):
    log, dropped, ended = scan(video, tmp_path / "rec", lossy=False)
    assert dropped == 0 and ended == 1.0  # the end of the file is not a drop
    assert len(log.images) == N_FRAMES
    assert log.images[0].shape == (48, 64)  # grey, cropped
    assert np.all(np.diff(log.frame_times) > 0)
    index = np.array([np.median(im) for im in log.images]) / (5 * 0.587)  # BGR green -> grey
    assert np.allclose(index, np.arange(N_FRAMES), atol=1.0)


def test_lost_reads_are_reported_as_dropped_frames(video, tmp_path):
    log, dropped, ended = scan(video, tmp_path / "rec", lossy=True)
    assert dropped == len(LOST) and ended == 1.0
    assert len(log.images) == N_FRAMES - len(LOST)
    assert np.all(np.diff(log.frame_times) > 0)
    index = np.round(np.array([np.median(im) for im in log.images]) / (5 * 0.587)).astype(int)
    assert set(range(N_FRAMES)) - set(index.tolist()) == set(LOST)
