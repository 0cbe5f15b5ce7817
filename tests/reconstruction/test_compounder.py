"""The Compounder in a diagram beside a Recorder: its volumes equal the offline ones."""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from rsv_drake.errors import RsvError
from rsv_drake.imaging.probe import ProbeConfig
from rsv_drake.reconstruction.compounder import AddCompounder, Compounder, CompounderConfig
from rsv_drake.reconstruction.lobes import compound_lobes, image_to_probe_mm, lobe_sweeps
from rsv_drake.recording.recorder import Recorder
from rsv_drake.recording.sweep_log import SweepLogWriter, read_sweep_log

PROBE = ProbeConfig(
    width_m=0.018, depth_m=0.0128, n_elements=40, axial_spacing_m=0.4e-3, lateral_spacing_m=0.45e-3
)
CALIB = image_to_probe_mm(PROBE)
X_WN = RigidTransform(RollPitchYaw(0.02, -0.03, np.pi / 2), [0.6, 0.05, 0.2])
CONFIG = CompounderConfig(spacing_mm=0.5)
FRAME_PERIOD_S, FRAME_OFFSET_S, POSE_PERIOD_S = 1 / 30, 0.006, 0.005
IMAGE_CLOCK_S = 0.0021  # the scanner's frames start 2.1 ms after the robot's clock
RECORD = [(0.3, 2.6), (3.0, 5.3)]  # recording windows of lobe 0 and lobe 1 (s)
CENTRES_MM = [np.array([0.0, -5.0, 19.0]), np.array([0.0, 5.0, 19.0])]
SEMI_AXES_MM = np.array([6.0, 6.0, 4.0])


def _lobe(t: float) -> int:
    return 0 if t < 2.8 else 1


def _X_NP_mm(t: float) -> np.ndarray:
    """The probe's pose in N (mm): back and forth along x over its lobe, wobbling."""
    lobe = _lobe(t)
    s = t - RECORD[lobe][0]
    R = RollPitchYaw(np.radians(4 * np.sin(s / 0.4)), 0.0, np.radians(5 * np.sin(s / 0.3)))
    X = np.eye(4)
    X[:3, :3] = np.diag([1.0, -1.0, -1.0]) @ R.ToRotationMatrix().matrix()
    X[:3, 3] = [9.0 * np.sin(s / 0.5), CENTRES_MM[lobe][1] + np.sin(s), 25.0 + np.cos(s / 0.6)]
    return X


def _frame_index(t: float) -> int:
    return int(np.floor((t - IMAGE_CLOCK_S) / FRAME_PERIOD_S))


class _ScanPlayer(LeafSystem):
    """Plays a synthetic two-lobe scan: 30 Hz frames on the scanner's clock (every 9th with a mask
    of the wrong size, so it is recorded without one), the probe pose at the robot's time, the
    recording flag and the lobe."""

    def __init__(self):
        super().__init__()
        empty = np.zeros((1, 1), np.uint8)
        self.DeclareAbstractOutputPort("us.image", lambda: AbstractValue.Make(empty), self._image)
        self.DeclareVectorOutputPort("us.image_time", 1, self._image_time)
        self.DeclareAbstractOutputPort(
            "thyroid_mask", lambda: AbstractValue.Make(empty), self._mask
        )
        self.DeclareAbstractOutputPort(
            "probe.pose", lambda: AbstractValue.Make(RigidTransform()), self._pose
        )
        self.DeclareVectorOutputPort("recording", 1, self._recording)
        self.DeclareVectorOutputPort("lobe", 1, lambda c, o: o.SetAtIndex(0, _lobe(c.get_time())))
        self.DeclareVectorOutputPort("iiwa.position_measured", 7, lambda c, o: o.SetZero())
        self.DeclareVectorOutputPort("probe.wrench", 6, lambda c, o: o.SetZero())

    @staticmethod
    def _slice(k: int) -> tuple[np.ndarray, np.ndarray]:
        t = k * FRAME_PERIOD_S + IMAGE_CLOCK_S
        v, u = np.mgrid[0 : PROBE.n_rows, 0 : PROBE.n_cols]
        pix = np.stack([u.ravel(), v.ravel(), np.zeros(u.size), np.ones(u.size)])
        p = (_X_NP_mm(t) @ CALIB @ pix)[:3].T
        inside = (((p - CENTRES_MM[_lobe(t)]) / SEMI_AXES_MM) ** 2).sum(-1) <= 1.0
        mask = inside.reshape(u.shape).astype(np.uint8)
        image = (np.where(mask, 160, 45) + (7 * u + 3 * v + k) % 50).astype(np.uint8)
        image[:, :2] = 0  # uncoupled columns
        return image, mask

    def _image(self, context, output):
        output.set_value(self._slice(_frame_index(context.get_time()))[0])

    def _mask(self, context, output):
        k = _frame_index(context.get_time())
        mask = self._slice(k)[1]
        output.set_value(mask if k % 9 else mask[:-1])

    def _image_time(self, context, output):
        output.SetAtIndex(0, _frame_index(context.get_time()) * FRAME_PERIOD_S + IMAGE_CLOCK_S)

    def _pose(self, context, output):
        X = _X_NP_mm(context.get_time())
        X[:3, 3] *= 1e-3
        output.set_value(X_WN @ RigidTransform(X))

    def _recording(self, context, output):
        t = context.get_time()
        output.SetAtIndex(0, float(any(a <= t < b for a, b in RECORD)))


def _variant(calib: np.ndarray) -> np.ndarray:
    """A frame grabber's calibration: 0.9 x the pixel spacing, the image turned 3 degrees in its
    plane (about P x) and 2 mm deeper."""
    T = RigidTransform(RollPitchYaw(np.radians(3.0), 0.0, 0.0), [0.0, 0.0, 2.0]).GetAsMatrix4()
    return T @ calib @ np.diag([0.9, 0.9, 1.0, 1.0])


def _simulate(directory, calibs: dict, t_end: float, config=CONFIG, finish=True):
    builder = DiagramBuilder()
    player = builder.AddSystem(_ScanPlayer())
    writer = SweepLogWriter(directory)
    rec = builder.AddSystem(
        Recorder(
            writer,
            frame_period_s=FRAME_PERIOD_S,
            frame_offset_s=FRAME_OFFSET_S,
            pose_period_s=POSE_PERIOD_S,
        )
    )
    shared = ("us.image", "us.image_time", "thyroid_mask", "probe.pose", "recording", "lobe")
    for name in (*shared, "iiwa.position_measured", "probe.wrench"):
        builder.Connect(player.GetOutputPort(name), rec.GetInputPort(name))
    compounders = {}
    for key, calib in calibs.items():
        comp = AddCompounder(
            builder,
            config,
            image_to_probe_mm=calib,
            X_WN=X_WN,
            frame_period_s=FRAME_PERIOD_S,
            frame_offset_s=FRAME_OFFSET_S,
            pose_period_s=POSE_PERIOD_S,
        )
        comp.set_name(f"compounder_{key}")
        for name in shared:
            builder.Connect(player.GetOutputPort(name), comp.GetInputPort(name))
        compounders[key] = comp
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.AdvanceTo(t_end)
    if finish:
        diagram.ForcedPublish(sim.get_context())  # a pose at the end, to both
        writer.close()
    ctx = sim.get_context()
    return {k: (c, c.GetMyContextFromRoot(ctx)) for k, c in compounders.items()}, sim


def assert_same_volumes(a, b) -> None:
    assert a.sides == b.sides and a.frames == b.frames and a.dropped_frames == b.dropped_frames
    assert len(a.bmode) == len(b.bmode) and len(a.masks) == len(b.masks)
    for va, vb in zip(a.masks + a.bmode + [a.union], b.masks + b.bmode + [b.union], strict=True):
        assert va.grid.shape_xyz == vb.grid.shape_xyz and va.grid.origin_mm == vb.grid.origin_mm
        assert np.array_equal(va.data, vb.data)
    assert a.lobe_ml == b.lobe_ml and a.volume_ml == b.volume_ml and a.dropped_ml == b.dropped_ml


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    directory = tmp_path_factory.mktemp("compounder") / "recording"
    systems, _ = _simulate(directory, {"default": CALIB, "variant": _variant(CALIB)}, 5.4023)
    return directory, systems


def _offline(directory, calib, **kwargs):
    sweeps = lobe_sweeps(read_sweep_log(directory), X_WN.GetAsMatrix4(), **kwargs)
    return compound_lobes(sweeps, None, image_to_probe=calib, spacing_mm=CONFIG.spacing_mm)


def test_volumes_equal_the_offline_reconstruction_of_the_recording(scan):
    directory, systems = scan
    comp, ctx = systems["default"]
    online = comp.volumes(ctx)
    assert comp.volumes(ctx) is online  # idempotent
    assert_same_volumes(online, _offline(directory, CALIB))
    # the same samples as the Recorder: each frame's pose in N to the last bit
    sweeps = lobe_sweeps(read_sweep_log(directory), X_WN.GetAsMatrix4(), images=False)
    for lobe, sw in enumerate(sweeps):
        times, poses = comp.compounding(ctx).compounded_frames(lobe)
        assert np.array_equal(times, sw.times) and np.array_equal(poses, sw.X_NP_mm)
    assert online.sides == ["right", "left"] and min(online.frames) > 50
    assert all(d["no mask"] > 0 for d in online.dropped_frames)
    truth = 4 / 3 * np.pi * np.prod(SEMI_AXES_MM) / 1000
    assert online.lobe_ml == pytest.approx([truth, truth], rel=0.1)
    # the running figures: the majority of the votes so far (before hole filling), the union
    lobe_ml = comp.GetOutputPort("lobe_volume_ml").Eval(ctx)[0]
    total_ml = comp.GetOutputPort("volume_ml").Eval(ctx)[0]
    assert lobe_ml == comp.compounding(ctx).lobe_volume_ml(1)
    assert total_ml == comp.compounding(ctx).volume_ml()
    # frames up to 0.6 mm apart on 0.5 mm voxels: the holes filled at the end are missing
    assert 0.7 * online.lobe_ml[1] < lobe_ml < online.lobe_ml[1]
    assert 0.7 * online.volume_ml < total_ml < online.volume_ml


def test_a_frame_grabbers_calibration_changes_the_volume_as_offline(scan):
    directory, systems = scan
    default = systems["default"][0].volumes(systems["default"][1])
    comp, ctx = systems["variant"]
    variant = comp.volumes(ctx)
    assert abs(variant.volume_ml / default.volume_ml - 1) > 0.05
    assert_same_volumes(variant, _offline(directory, _variant(CALIB)))


def test_running_outputs_follow_the_sweep_and_a_clone_shares_it(tmp_path):
    config = CompounderConfig(spacing_mm=0.5, bmode=False)
    systems, sim = _simulate(tmp_path / "rec", {"default": CALIB}, 0.2, config, finish=False)
    comp, ctx = systems["default"]
    assert comp.GetOutputPort("volume_ml").Eval(ctx)[0] == 0.0  # not recording yet
    seen = []
    for t in (0.45, 0.6, 2.0):  # over the lobe (0.7 to 1.5 s: past its end)
        sim.AdvanceTo(t)
        seen.append(comp.GetOutputPort("lobe_volume_ml").Eval(ctx)[0])
    assert 0 < seen[0] < seen[1] < seen[2]  # never a stale cached value
    assert comp.GetOutputPort("volume_ml").Eval(ctx)[0] == seen[2]
    clone = comp.GetMyContextFromRoot(sim.get_context().Clone())
    assert comp.compounding(clone) is comp.compounding(ctx)  # the documented caveat
    with pytest.raises(RsvError, match="never initialized"):
        comp.volumes(comp.CreateDefaultContext())


def test_bad_arguments_are_refused():
    with pytest.raises(RsvError, match="4x4"):
        Compounder(
            CONFIG,
            image_to_probe_mm=np.eye(3),
            X_WN=X_WN,
            frame_period_s=FRAME_PERIOD_S,
            frame_offset_s=FRAME_OFFSET_S,
            pose_period_s=POSE_PERIOD_S,
        )
    with pytest.raises(RsvError, match="pose_period_s"):
        Compounder(
            CONFIG,
            image_to_probe_mm=CALIB,
            X_WN=X_WN,
            frame_period_s=FRAME_PERIOD_S,
            frame_offset_s=FRAME_OFFSET_S,
            pose_period_s=0.0,
        )
