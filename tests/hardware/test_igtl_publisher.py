"""``IgtlPublisher``: the live scan over OpenIGTLink, received by pyigtl clients (as Slicer's
OpenIGTLinkIF would).

A small diagram moves a probe at a known rate and makes a frame every 1/30 s; two clients get
every frame's IMAGE with ImageToReference = X_NP(t_frame) @ ImageToProbe, the TRANSFORM, the
mask IMAGE and the force STRING, stamped with the frame's time; a client that leaves is counted
and the other keeps receiving; a taken port is a one-line error. Sockets bind 127.0.0.1.
"""

import time

import numpy as np
import pytest
from igtl_helpers import free_port, messages_of, our_threads, pyigtl_client, wait_until
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource

from rsv_drake.errors import DefinitionError, RsvError
from rsv_drake.hardware.igtl_publisher import (
    AddIgtlPublisher,
    IgtlPublisherConfig,
)
from rsv_drake.imaging.calibration import centred_image_to_probe_mm

pytest.importorskip("pyigtl")

SHAPE = (24, 16)
CALIB = centred_image_to_probe_mm((0.2, 0.1), SHAPE[1] * 0.2)
X_WN = RigidTransform(RollPitchYaw(0.0, 0.0, np.pi), [0.62, 0.0, 0.20])


def X_WP_at(t: float) -> RigidTransform:
    """The probe moves 10 mm/s along x and turns 0.2 rad/s about z (slerp and lerp exact)."""
    return RigidTransform(RotationMatrix.MakeZRotation(0.2 * t), [0.55 + 0.01 * t, 0.02, 0.22])


class _Probe(LeafSystem):
    def __init__(self):
        super().__init__()
        self.DeclareAbstractOutputPort(
            "X_WP",
            lambda: AbstractValue.Make(RigidTransform()),
            lambda c, out: out.set_value(X_WP_at(c.get_time())),
        )


class _Scanner(LeafSystem):
    """A frame every 1/30 s: pixels = frame number, time = the frame's."""

    def __init__(self):
        super().__init__()
        self._s = self.DeclareDiscreteState(np.array([-1.0, -1.0]))  # time, number
        self.DeclarePeriodicDiscreteUpdateEvent(1 / 30, 0.0, self._frame)
        self.DeclareVectorOutputPort(
            "time", 1, lambda c, out: out.SetAtIndex(0, c.get_discrete_state(self._s).value()[0])
        )
        self.DeclareAbstractOutputPort(
            "image",
            lambda: AbstractValue.Make(np.zeros((1, 1), np.uint8)),
            self._image,
        )

    def _frame(self, context, state):
        n = context.get_discrete_state(self._s).value()[1] + 1
        state.get_mutable_vector(self._s).SetFromVector([context.get_time(), n])

    def _image(self, context, out):
        n = context.get_discrete_state(self._s).value()[1]
        out.set_value(np.full(SHAPE, int(n) % 256, np.uint8) if n >= 0 else np.zeros((1, 1)))


def _build(config: IgtlPublisherConfig):
    builder = DiagramBuilder()
    scanner = builder.AddSystem(_Scanner())
    probe = builder.AddSystem(_Probe())
    mask = np.zeros(SHAPE, np.uint8)
    mask[5:10, 3:9] = 1
    mask_src = builder.AddSystem(ConstantValueSource(AbstractValue.Make(mask)))
    force = builder.AddSystem(ConstantVectorSource([4.987]))
    pub = AddIgtlPublisher(
        builder,
        config,
        image=scanner.GetOutputPort("image"),
        image_time=scanner.GetOutputPort("time"),
        pose=probe.GetOutputPort("X_WP"),
        mask=mask_src.get_output_port(),
        force=force.get_output_port(),
        image_to_probe_mm=CALIB,
        X_WN=X_WN,
        frame_period_s=1 / 30,
        frame_offset_s=0.006,
        pose_period_s=0.005,
    )
    return builder.Build(), pub, mask


def _X_NP_mm(t: float) -> np.ndarray:
    X = (X_WN.inverse() @ X_WP_at(t)).GetAsMatrix4()
    X[:3, 3] *= 1e3
    return X


def test_publisher_config_is_validated():
    for field, value, match in (
        ("port", 70000, r"igtl.port must be a TCP port in \[0, 65535\]"),
        ("time_stamps", "utc", "igtl.time_stamps must be one of"),
        ("max_queued_frames", 0, "max_queued_frames must be a whole number >= 1"),
        ("mask_device", "M" * 21, "20-byte device name"),
    ):
        config = IgtlPublisherConfig()
        setattr(config, field, value)
        with pytest.raises(DefinitionError, match=match):
            config.validate()


def test_two_clients_get_every_frame_placed_where_the_probe_was():
    port = free_port()
    config = IgtlPublisherConfig(port=port, time_stamps="loop_clock", wait_for_client_s=5.0)
    diagram, pub, mask = _build(config)
    with pyigtl_client(port) as a, pyigtl_client(port) as b:
        sim = Simulator(diagram)
        sim.Initialize()
        assert wait_until(lambda: pub.server.clients == 2)
        sim.AdvanceTo(0.5)
        assert wait_until(lambda: len(messages_of(b, "ContactForce")) == 15)
        b.stop()  # Slicer closes its connector: counted, the stream goes on
        assert wait_until(lambda: pub.server.disconnects == 1 and pub.server.clients == 1)
        sim.AdvanceTo(1.0)
        sent = pub.frames_published(pub.GetMyContextFromRoot(sim.get_context()))
        assert sent == 30  # frames at 0, 1/30, ..., 29/30 s
        assert wait_until(lambda: len(messages_of(a, "ContactForce")) == sent)
        images = messages_of(a, "Image_Reference")
        poses = messages_of(a, "ProbeToReference")
        masks = messages_of(a, "Mask_Reference")
        forces = messages_of(a, "ContactForce")
    pub.close()
    assert not our_threads()
    assert len(images) == len(poses) == len(masks) == sent
    for k, (img, tfm, msk, f) in enumerate(zip(images, poses, masks, forces, strict=True)):
        t = k / 30
        assert img.timestamp == pytest.approx(t, abs=1e-6) and tfm.timestamp == img.timestamp
        assert img.header_version == 2 and img.world_coordinate_system == "ras"
        assert img.image.shape == (1, *SHAPE) and np.all(img.image == k)
        # the frame's pose at its own time, composed with the calibration (float32 on the wire)
        assert np.allclose(img.ijk_to_world_matrix, _X_NP_mm(t) @ CALIB, atol=1e-3)
        assert np.allclose(tfm.matrix, _X_NP_mm(t), atol=1e-3)
        assert tfm.metadata == {"TransformStatus": "OK"}
        assert np.array_equal(msk.image[0], mask)
        assert np.allclose(msk.ijk_to_world_matrix, img.ijk_to_world_matrix)
        assert f.string == "4.987"


def test_host_clock_stamps_are_the_hosts_utc_time_of_the_frame():
    port = free_port()
    config = IgtlPublisherConfig(port=port, wait_for_client_s=5.0, mask_device="", force_device="")
    diagram, pub, _ = _build(config)
    with pyigtl_client(port) as client:
        sim = Simulator(diagram)
        sim.Initialize()
        before = time.time()
        sim.AdvanceTo(0.1)
        after = time.time()
        assert wait_until(lambda: len(messages_of(client, "ProbeToReference")) == 3)
        stamps = [m.timestamp for m in messages_of(client, "Image_Reference")]
    pub.close()
    # each frame was sent 6 ms (loop time) after it was made: stamped that much before sending
    assert before - 0.01 <= stamps[0] and stamps[-1] <= after
    assert messages_of(client, "Mask_Reference") == messages_of(client, "ContactForce") == []


def test_a_taken_port_is_a_one_line_error():
    port = free_port()
    diagram, pub, _ = _build(IgtlPublisherConfig(port=port))
    Simulator(diagram).Initialize()
    other, pub2, _ = _build(IgtlPublisherConfig(port=port))
    with pytest.raises(
        RsvError, match=rf"cannot serve OpenIGTLink on 127\.0\.0\.1:{port} \(in use\)"
    ):
        Simulator(other).Initialize()
    pub.close()
    pub2.close()
    # port 0: any free port, which the publisher reports
    diagram, pub, _ = _build(IgtlPublisherConfig(port=0))
    Simulator(diagram).Initialize()
    assert pub.port > 0
    pub.close()
    assert not our_threads()
