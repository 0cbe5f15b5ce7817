"""``rsv scan --igtl-port``: the simulated scan streams to a pyigtl client (as to 3D Slicer).

The command line's scenario (``--igtl-port``, the oracle, one lobe, quick guidance, 10 Hz
frames, 4.5 s of scan: the first end found at about 2.5 s, then recording) runs with a pyigtl
client connected; the client receives every frame the recording holds, with the same pixels and
mask, stamped with the frame's time, and a matrix that places it where the recording's poses
say: ImageToReference = X_NW X_WP(t_frame) ImageToProbe, X_WP interpolated from the recorded
poses as the compounding does.
"""

import argparse

import numpy as np
import pytest
from igtl_helpers import free_port, messages_of, our_threads, pyigtl_client

pytest.importorskip("pyigtl")


def test_the_scan_flag_sets_the_scenarios_publisher(tmp_path):
    from rsv_drake.apps.scan import cli

    parser = argparse.ArgumentParser()
    cli.register(parser.add_subparsers())
    s = cli.scenario_from_args(parser.parse_args(["scan", "--out", str(tmp_path / "o")]))
    assert s.igtl is None
    s = cli.scenario_from_args(
        parser.parse_args(
            ["scan", "--igtl-port", "18950", "--scenario-text", "igtl: {time_stamps: loop_clock}"]
            + ["--out", str(tmp_path / "o")]
        )
    )
    assert s.igtl.port == 18950 and s.igtl.time_stamps == "loop_clock"
    assert s.igtl.host == "127.0.0.1" and s.igtl.image_device == "Image_Reference"


@pytest.mark.slow
def test_rsv_scan_streams_every_recorded_frame_where_the_recording_places_it(tmp_path):
    """The must-show (b)."""
    from rsv_drake.apps.scan import cli
    from rsv_drake.apps.scan.run import run
    from rsv_drake.reconstruction.interpolation import interpolate_poses
    from rsv_drake.recording.sweep_log import read_sweep_log

    port = free_port()
    parser = argparse.ArgumentParser()
    cli.register(parser.add_subparsers())
    quick = "{step_m: 0.01, speed_m_per_s: 0.03, presence_window_s: 0.4, min_frames_in_window: 3, "
    quick += "settle_s: 0.5}"
    args = parser.parse_args(
        ["scan", "--igtl-port", str(port), "--segmenter", "oracle", "--lobes", "right"]
        + ["--seed", "3", "--max-sim-time", "4.5", "--out", str(tmp_path / "scan")]
        + [
            "--scenario-text",
            f"ultrasound: {{rate_hz: 10.0}}\nguidance: {quick}\n"
            "igtl: {time_stamps: loop_clock, wait_for_client_s: 20.0, max_queued_frames: 1000}",
        ]
    )
    scenario = cli.scenario_from_args(args)
    built = {}
    with pyigtl_client(port) as client:
        result = run(scenario, on_built=lambda scan, ctx: built.update(scan=scan, ctx=ctx))
        scan, ctx = built["scan"], built["ctx"]
        published = scan.igtl.frames_published(scan.igtl.GetMyContextFromRoot(ctx))
        received = messages_of(client, "Image_Reference")
        assert len(received) == published  # the server closed after sending all it had
        poses = {m.timestamp: m for m in messages_of(client, "ProbeToReference")}
        masks = {m.timestamp: m for m in messages_of(client, "Mask_Reference")}
        forces = {m.timestamp: float(m.string) for m in messages_of(client, "ContactForce")}
    assert not our_threads()
    log = read_sweep_log(scenario.recorder.directory)
    n = log.frame_times.size
    assert result.frames_recorded == n >= 10
    assert published > n  # the stream has the whole scan, the recording its sweeps
    by_time = {round(m.timestamp, 6): m for m in received}
    X_WP, ok = interpolate_poses(log.pose_times, log.X_WP, log.frame_times)
    assert ok.all()
    X_NW = scan.scenario.X_WN().inverse().GetAsMatrix4()
    calib = scan.geometry.image_to_probe_mm
    errors = []
    for k in range(n):
        message = by_time[round(float(log.frame_times[k]), 6)]  # every recorded frame is there
        assert np.array_equal(message.image[0], log.images[k])
        assert np.array_equal(masks[message.timestamp].image[0], log.masks[k])
        X_NP = X_NW @ X_WP[k]
        X_NP[:3, 3] *= 1e3
        errors.append(np.abs(message.ijk_to_world_matrix - X_NP @ calib).max())
        assert np.allclose(poses[message.timestamp].matrix, X_NP, atol=1e-3)
        assert 2.0 < forces[message.timestamp] < 8.0  # N, about the 5 N setpoint
    assert max(errors) < 1e-3, max(errors)  # mm, float32 on the wire
    assert len(forces) == published
