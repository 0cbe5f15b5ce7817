"""``!IgtlImages``: frames and tracked poses from an OpenIGTLink server (PlusServer).

A pyigtl server (the PlusServer stand-in) plays a synthetic tracked sweep, IMAGE and TRANSFORM
with PLUS's device names, header version 2 and ``TransformStatus`` metadata, into the image source
in a small diagram, frame by frame: every frame and pose arrives, with its time stamp on the
loop's clock. A server that goes away is a counted disconnect (then a reconnect), no server is a
one-line error, a frame of the wrong size is one too; no thread, socket or signal handler is
left behind. Every socket binds 127.0.0.1 on a free port.
"""

import copy

import numpy as np
import pytest
from igtl_helpers import (
    free_port,
    our_threads,
    pyigtl_server,
    signal_handlers,
    synthetic_sweep,
    wait_until,
)
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from rsv_drake.errors import DefinitionError, RsvError
from rsv_drake.hardware.igtl_images import IgtlImages, loop_time, rigid_from_mm
from rsv_drake.scenario import load_scenario

pyigtl = pytest.importorskip("pyigtl")

SHAPE, SPACING = (40, 30), (0.2, 0.1)


def _source(port: int, **fields) -> IgtlImages:
    fields = {"connect_timeout_s": 5.0, "reconnect_period_s": 0.05, **fields}
    return IgtlImages(port=port, image_shape=list(SHAPE), pixel_spacing_mm=list(SPACING), **fields)


def _diagram(source: IgtlImages):
    """The source alone in a diagram, every output exported; its simulator and receiver."""
    builder = DiagramBuilder()
    for name, port in source.add_to(builder, poll_period_s=0.005).items():
        builder.ExportOutput(port, name)
    diagram = builder.Build()
    return diagram, Simulator(diagram), diagram.GetSubsystemByName("us.igtl_receiver")


def _plus_messages(image, image_to_reference, probe_to_reference, *, stamp, pose_stamp):
    """IMAGE Image_Reference and TRANSFORM ProbeToReference as PlusServer packs them."""
    img = pyigtl.ImageMessage(
        image[np.newaxis],
        ijk_to_world_matrix=image_to_reference,
        world_coordinate_system="ras",
        timestamp=stamp,
        device_name="Image_Reference",
    )
    tfm = pyigtl.TransformMessage(
        probe_to_reference, timestamp=pose_stamp, device_name="ProbeToReference"
    )
    for m in (img, tfm):
        m.header_version = 2
    tfm.metadata = {"TransformStatus": "OK"}
    return img, tfm


def test_the_scenario_takes_igtl_images_on_the_hardware_station_only():
    s = load_scenario(
        data="robot: !LcmIiwa {lcm_url: 'memq://igtl_cfg'}\n"
        "ultrasound: !IgtlImages {port: 18944, device_time_offset_s: -0.02}"
    )
    assert isinstance(s.ultrasound, IgtlImages) and s.ultrasound.host == "127.0.0.1"
    sim = load_scenario(data="ultrasound: {}")
    # the defaults describe robot-sim's frames: the simulated probe's calibration and size
    assert np.array_equal(
        s.ultrasound.geometry().image_to_probe_mm, sim.ultrasound.geometry().image_to_probe_mm
    )
    assert s.ultrasound.geometry().shape == sim.ultrasound.geometry().shape
    with pytest.raises(DefinitionError, match="needs a real robot"):
        load_scenario(data="ultrasound: !IgtlImages {}")
    for bad, match in (
        ({"port": 0}, "ultrasound.port must be a TCP port"),
        ({"time_stamps": "device"}, "ultrasound.time_stamps must be one of"),
        ({"image_device": ""}, "image_device is empty"),
        ({"transform_device": "ProbeToReferenceToTracker"}, "20-byte device name"),
        ({"connect_timeout_s": 0.0}, "connect_timeout_s and reconnect_period_s must be > 0"),
    ):
        source = _source(1)
        for name, value in bad.items():
            setattr(source, name, value)
        with pytest.raises(DefinitionError, match=match):
            source.validate()


def test_message_stamps_map_to_the_loop_clock():
    # host clock: as old on the loop's clock as on the host's
    t = loop_time(
        1.7e9 + 0.25,
        offset_s=0.01,
        time_stamps="host_clock",
        loop_now_s=12.0,
        host_now_s=1.7e9 + 0.30,
    )
    assert t == pytest.approx(12.0 - 0.04, abs=1e-6)
    t = loop_time(3.5, offset_s=-0.02, time_stamps="loop_clock", loop_now_s=9.0, host_now_s=0.0)
    assert t == pytest.approx(3.48, abs=1e-12)
    X = rigid_from_mm(np.array([[0, -1, 0, 10], [1, 0, 0, 20], [0, 0, 1, 30], [0, 0, 0, 1.0]]))
    assert np.allclose(X.translation(), [0.01, 0.02, 0.03])
    with pytest.raises(RsvError, match="not a rigid transform"):
        rigid_from_mm(np.diag([2.0, 1.0, 1.0, 1.0]))


def test_no_server_is_a_one_line_error_that_leaves_no_thread():
    diagram, sim, receiver = _diagram(_source(free_port(), connect_timeout_s=0.3))
    with pytest.raises(RsvError, match=r"no OpenIGTLink server at 127\.0\.0\.1:\d+ within 0\.3 s"):
        sim.Initialize()
    assert not our_threads()


def test_a_pyigtl_server_plays_a_tracked_sweep_and_every_frame_and_pose_arrives(capfd):
    """The must-show (a): 45 frames and poses (1.5 s at 30 Hz), taken one by one."""
    n = 45
    images, image_to_ref, probe_to_ref, image_to_probe = synthetic_sweep(n, SHAPE, SPACING)
    offset = -0.010  # the device clock runs 10 ms ahead of the loop's
    handlers = signal_handlers()
    port = free_port()
    with pyigtl_server(port) as server:
        source = _source(port, time_stamps="loop_clock", device_time_offset_s=offset)
        assert np.allclose(source.geometry().image_to_probe_mm, image_to_probe)
        diagram, sim, receiver = _diagram(source)
        ctx = sim.get_mutable_context()
        sim.Initialize()
        assert wait_until(server.is_connected)
        got = []
        for k in range(n):
            stamp = k / 30.0  # the device's clock; the pose is sampled 5 ms after the frame
            sim.AdvanceTo(max(ctx.get_time(), stamp + 0.005))
            for m in _plus_messages(
                images[k], image_to_ref[k], probe_to_ref[k], stamp=stamp, pose_stamp=stamp + 0.005
            ):
                server.send_message(m, wait=True)

            def took_it(k=k):
                sim.AdvanceTo(ctx.get_time() + 0.005)
                out = diagram.GetOutputPort
                return (
                    out("us.frames_received").Eval(ctx)[0] == k + 1
                    and out("us.tracked_pose_time").Eval(ctx)[0] > out("us.image_time").Eval(ctx)[0]
                )

            assert wait_until(took_it, timeout_s=5.0, step_s=0.0), f"frame {k} never arrived"
            out = {name: diagram.GetOutputPort(name).Eval(ctx) for name in receiver.OUTPUTS}
            got.append({name: copy.copy(value) for name, value in out.items()})
        link = receiver.link
        assert link.frames_in == n and link.poses_in == n and link.bad_messages == 0
    for k, out in enumerate(got):
        assert np.array_equal(out["us.image"], images[k])
        assert out["us.image_device_time"][0] == pytest.approx(k / 30.0, abs=1e-6)
        assert out["us.image_time"][0] == pytest.approx(k / 30.0 + offset, abs=1e-6)
        assert out["us.tracked_pose_time"][0] == pytest.approx(k / 30.0 + 0.005 + offset, abs=1e-6)
        X = out["us.tracked_pose"].GetAsMatrix4()
        assert np.allclose(X[:3, :3], probe_to_ref[k][:3, :3], atol=1e-6)
        assert np.allclose(X[:3, 3] * 1e3, probe_to_ref[k][:3, 3], atol=1e-4)  # float32 mm
    assert got[-1]["us.frames_received"][0] == n and got[-1]["us.dropped_frames"][0] == 0
    # the server stopped: a counted disconnect, one warning line, no traceback
    assert wait_until(lambda: receiver.link.disconnects == 1)
    sim.AdvanceTo(ctx.get_time() + 0.01)
    assert diagram.GetOutputPort("us.link_disconnects").Eval(ctx)[0] == 1
    receiver.close()
    assert not our_threads()
    assert signal_handlers() == handlers
    assert "Traceback" not in capfd.readouterr().err


def test_frames_replaced_before_the_loop_took_them_count_as_dropped_and_it_reconnects():
    images, image_to_ref, probe_to_ref, _ = synthetic_sweep(6, SHAPE, SPACING)
    port = free_port()
    source = _source(port, time_stamps="loop_clock", transform_device="")
    with pyigtl_server(port) as server:
        diagram, sim, receiver = _diagram(source)
        ctx = sim.get_mutable_context()
        sim.Initialize()
        assert wait_until(server.is_connected)
        for k in range(3):  # three frames while the loop stands still: it takes the last
            img, _ = _plus_messages(
                images[k], image_to_ref[k], probe_to_ref[k], stamp=0, pose_stamp=0
            )
            server.send_message(img, wait=True)
        assert wait_until(lambda: receiver.link.frames_in == 3)
        sim.AdvanceTo(0.01)
        assert diagram.GetOutputPort("us.frames_received").Eval(ctx)[0] == 1
        assert np.array_equal(diagram.GetOutputPort("us.image").Eval(ctx), images[2])
        img, _ = _plus_messages(images[3], image_to_ref[3], probe_to_ref[3], stamp=0, pose_stamp=0)
        server.send_message(img, wait=True)
        assert wait_until(lambda: receiver.link.frames_in == 4)
        sim.AdvanceTo(0.02)
        assert diagram.GetOutputPort("us.dropped_frames").Eval(ctx)[0] == 0  # none in between
    # PlusServer restarts on the same port: the link reconnects and frames flow again
    assert wait_until(lambda: receiver.link.disconnects == 1)
    with pyigtl_server(port) as server:
        assert wait_until(server.is_connected)
        for k in (4, 5):
            img, _ = _plus_messages(
                images[k], image_to_ref[k], probe_to_ref[k], stamp=0, pose_stamp=0
            )
            server.send_message(img, wait=True)
            assert wait_until(lambda k=k: receiver.link.frames_in == k + 1)
        sim.AdvanceTo(0.03)
        assert diagram.GetOutputPort("us.frames_received").Eval(ctx)[0] == 3
        assert diagram.GetOutputPort("us.dropped_frames").Eval(ctx)[0] == 1  # frame 4 replaced
        assert diagram.GetOutputPort("us.link_disconnects").Eval(ctx)[0] == 1
        # a frame of another size than the calibration's is a one-line error
        img, _ = _plus_messages(
            np.zeros((8, 9), np.uint8), image_to_ref[0], probe_to_ref[0], stamp=0, pose_stamp=0
        )
        server.send_message(img, wait=True)
        assert wait_until(lambda: receiver.link.frames_in == 7)
        with pytest.raises(RsvError, match=r"frames are 8 x 9 pixels but ultrasound.image_shape"):
            sim.AdvanceTo(0.04)
    receiver.close()
    assert not our_threads()


def test_a_corrupt_message_is_dropped_and_a_foreign_stream_is_a_counted_disconnect(capfd):
    """A raw server sends a frame whose CRC fails, a good one, then bytes that are no
    OpenIGTLink header: one bad message, one frame, one disconnect, no traceback."""
    import socket
    import threading

    images, image_to_ref, probe_to_ref, _ = synthetic_sweep(2, SHAPE, SPACING)
    good = [
        _plus_messages(images[k], image_to_ref[k], probe_to_ref[k], stamp=k, pose_stamp=k)[0].pack()
        for k in range(2)
    ]
    corrupt = bytearray(good[0])
    corrupt[-1] ^= 0xFF  # a pixel flipped after the CRC was computed
    listener = socket.create_server(("127.0.0.1", 0))
    port = listener.getsockname()[1]
    sent = threading.Event()

    def serve():
        conn, _ = listener.accept()
        with conn:
            conn.sendall(bytes(corrupt) + good[1])
            sent.wait(5)
            conn.sendall(b"GET / HTTP/1.1\r\n" + b"x" * 60)  # not OpenIGTLink
            try:
                conn.recv(1)  # until the receiver hangs up
            except ConnectionResetError:
                pass

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    diagram, sim, receiver = _diagram(_source(port, time_stamps="loop_clock", transform_device=""))
    sim.Initialize()
    link = receiver.link
    assert wait_until(lambda: link.frames_in == 1 and link.bad_messages == 1)
    sim.AdvanceTo(0.01)
    assert np.array_equal(diagram.GetOutputPort("us.image").Eval(sim.get_context()), images[1])
    sent.set()
    assert wait_until(lambda: link.disconnects == 1)
    receiver.close()
    thread.join(5)
    listener.close()
    assert not our_threads()
    err = capfd.readouterr().err
    assert "Traceback" not in err
