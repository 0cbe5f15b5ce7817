"""The hardware station's ports match the simulation station's; LCM URLs and image messages."""

import numpy as np
import pytest
from drake import lcmt_image
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from rsv_drake.errors import DefinitionError, RsvError
from rsv_drake.hardware.lcm_bus import check_lcm_url, get_lcm
from rsv_drake.hardware.lcm_images import (
    LcmImageDecoder,
    UsImageLcmPublisher,
    decode_image,
    encode_image,
)
from rsv_drake.scenario import load_scenario
from rsv_drake.station import (
    IMAGE_OUTPUTS,
    SIM_ONLY_OUTPUTS,
    STATION_INPUTS,
    STATION_OUTPUTS,
    MakeStation,
)


def hw_scenario(url="memq://ports", mode="torque_only", ultrasound=None):
    source = ultrasound or f"!LcmImages {{lcm_url: '{url}'}}"
    return load_scenario(
        data=f"robot: !LcmIiwa {{lcm_url: '{url}', driver: {{control_mode: {mode}}}}}\n"
        f"ultrasound: {source}"
    )


def ports(station):
    ins = {station.get_input_port(i).get_name() for i in range(station.num_input_ports())}
    outs = {station.get_output_port(i).get_name() for i in range(station.num_output_ports())}
    return ins, outs


def _video(path, n=3, size=(32, 24)):
    import cv2

    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, size)
    for _ in range(n):
        w.write(np.zeros((size[1], size[0], 3), np.uint8))
    w.release()
    return path


def test_both_stations_expose_the_same_ports(tmp_path):
    sim_in, sim_out = ports(MakeStation(load_scenario(data="ultrasound: {}")))
    video = _video(tmp_path / "v.avi")
    for hw in (hw_scenario(), hw_scenario(ultrasound=f"!FrameGrabber {{source: '{video}'}}")):
        hw_in, hw_out = ports(MakeStation(hw))
        assert hw_in == sim_in == set(STATION_INPUTS)
        assert hw_out == set(STATION_OUTPUTS) | set(IMAGE_OUTPUTS)
        # what the simulation has beyond the hardware is ground truth, never used by control
        assert sim_out - hw_out == set(SIM_ONLY_OUTPUTS)
    # without an image source neither has frames
    _, bare = ports(MakeStation(load_scenario()))
    assert bare == set(STATION_OUTPUTS) | {"probe.pose_true", "contact_results"}


def test_bad_backends_are_refused(tmp_path):
    with pytest.raises(DefinitionError, match="control_mode must be torque_only"):
        hw_scenario(mode="position_only")
    with pytest.raises(DefinitionError, match="needs a real robot"):
        load_scenario(data=f"ultrasound: !FrameGrabber {{source: '{_video(tmp_path / 'v.avi')}'}}")
    with pytest.raises(DefinitionError, match="not the simulated scanner"):
        hw_scenario(ultrasound="{}")
    with pytest.raises(DefinitionError, match="crop"):
        hw_scenario(ultrasound="!FrameGrabber {crop: [0, 0, 10]}")


def test_lcm_urls_stay_on_the_host():
    check_lcm_url("udpm://239.241.129.92:20185?ttl=0&recv_buf_size=2097152")
    check_lcm_url("memq://")
    with pytest.raises(RsvError, match="ttl=1"):
        check_lcm_url("udpm://239.241.129.92:20185?ttl=1")
    with pytest.raises(RsvError, match="neither"):
        check_lcm_url("tcpq://localhost:7700")
    assert get_lcm("memq://same") is get_lcm("memq://same")
    assert get_lcm("memq://same") is not get_lcm("memq://other")
    s = load_scenario(data="robot: !LcmIiwa {}\nultrasound: !LcmImages {}")
    assert "ttl=0" in s.robot.lcm_url and "ttl=0" in s.ultrasound.lcm_url
    with pytest.raises(RsvError, match="ttl=1"):
        load_scenario(data="robot: !LcmIiwa {lcm_url: 'udpm://239.1.1.1:1?ttl=1'}")


def test_image_message_round_trip_and_errors():
    img = np.random.default_rng(0).integers(0, 256, (90, 25), dtype=np.uint8)
    msg = lcmt_image.decode(encode_image(img, 1.25, 7).encode())
    assert msg.header.utime == 1_250_000 and msg.header.seq == 7
    assert np.array_equal(decode_image(msg), img)
    with pytest.raises(RsvError, match="2-D uint8"):
        encode_image(img.astype(np.float32), 0.0, 0)
    msg.data = msg.data[:100]
    msg.size = 100
    with pytest.raises(RsvError, match="cannot hold"):
        decode_image(msg)
    msg = encode_image(img, 0.0, 0)
    msg.pixel_format = lcmt_image.PIXEL_FORMAT_RGB
    with pytest.raises(RsvError, match="8-bit grey"):
        decode_image(msg)


def test_frames_cross_the_bus_stamped_on_arrival_and_gaps_count_as_drops():
    from pydrake.common.value import AbstractValue
    from pydrake.systems.lcm import LcmInterfaceSystem, LcmSubscriberSystem
    from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource

    lcm = get_lcm("memq://frames")
    b = DiagramBuilder()
    b.AddSystem(LcmInterfaceSystem(lcm))
    sub = b.AddSystem(LcmSubscriberSystem.Make("US_IMAGE", lcmt_image, lcm))
    dec = b.AddSystem(LcmImageDecoder(poll_period_s=0.005, latency_s=0.001))
    b.Connect(sub.get_output_port(), dec.get_input_port())
    diagram = b.Build()
    sim = Simulator(diagram)
    ctx = dec.GetMyContextFromRoot(sim.get_mutable_context())
    sim.Initialize()
    assert dec.GetOutputPort("us.image_time").Eval(ctx)[0] == -1.0  # nothing yet
    img = np.full((4, 3), 9, np.uint8)
    seen = []
    for k, seq in enumerate([0, 1, 4, 5]):  # frames 2 and 3 lost in transport
        lcm.Publish("US_IMAGE", encode_image(img + seq, 10.0 + seq, seq).encode(), 0.0)
        sim.AdvanceTo(0.02 * (k + 1))
        seen.append(dec.GetOutputPort("us.image_time").Eval(ctx)[0])
    assert np.all(np.diff(seen) > 0)  # the receiver's clock, not the sender's
    assert seen[0] < 0.02 and seen[-1] < 0.08
    assert dec.GetOutputPort("us.image_device_time").Eval(ctx)[0] == pytest.approx(15.0)
    assert dec.GetOutputPort("us.frames_received").Eval(ctx)[0] == 4
    assert dec.GetOutputPort("us.dropped_frames").Eval(ctx)[0] == 2
    assert np.array_equal(dec.GetOutputPort("us.image").Eval(ctx), img + 5)

    # the publisher sends a frame only when its time advances
    b = DiagramBuilder()
    pub = b.AddSystem(UsImageLcmPublisher(lcm, "US_TEST", poll_period_s=0.005))
    im = b.AddSystem(ConstantValueSource(AbstractValue.Make(img)))
    t = b.AddSystem(ConstantVectorSource([0.5]))
    b.Connect(im.get_output_port(), pub.GetInputPort("us.image"))
    b.Connect(t.get_output_port(), pub.GetInputPort("us.image_time"))
    got = []
    lcm.Subscribe("US_TEST", got.append)
    Simulator(b.Build()).AdvanceTo(0.1)
    lcm.HandleSubscriptions(0)
    assert len(got) == 1
