"""UltrasoundImageSynthesizer and its numerics: coupling, indentation, face pressure, ports, CLI.

Tiny diagrams with fixed inputs; the real contact is in test_station_imaging.py.
"""

from __future__ import annotations

import dataclasses
import json
import math

import cv2
import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.geometry import GeometryId
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import ContactResults
from pydrake.systems.analysis import Simulator

from rsv_drake.cli import main
from rsv_drake.errors import DefinitionError, RsvError
from rsv_drake.imaging.contact_coupling import (
    column_indentation,
    coupling_from_pressure,
    face_pressure_profile,
)
from rsv_drake.imaging.phantom_imager import PhantomImager
from rsv_drake.imaging.probe import (
    ProbeConfig,
    column_lateral_m,
    pixel_points_N,
    probe_config_from_overrides,
)
from rsv_drake.imaging.synthesizer_system import UltrasoundImageSynthesizer, make_synthesizer
from rsv_drake.imaging.views import contact_sheet, skin_pose_N
from rsv_drake.phantom.neck import NeckGeometry
from rsv_drake.robot import contact_analysis
from rsv_drake.robot.contact_analysis import ContactPatch
from rsv_drake.scenario import SimUltrasound, load_scenario, load_scenario_phantom

OUTPUTS = {"us.image", "us.label_truth", "us.coupling", "us.image_time"}


# -- numerics -----------------------------------------------------------------------------------


def test_coupling_from_pressure_is_a_smoothstep_between_threshold_and_full():
    p = np.array([-5.0, 0.0, 250.0, 1125.0, 2000.0, 1e5, np.nan])
    c = coupling_from_pressure(p, 250.0, 2000.0)
    assert np.allclose(c, [0, 0, 0, 0.5, 1, 1, 0])
    s = 0.25
    assert coupling_from_pressure(np.array([250 + s * 1750]))[0] == pytest.approx(
        3 * s**2 - 2 * s**3
    )
    dense = coupling_from_pressure(np.linspace(0, 3000, 301))
    assert np.all(np.diff(dense) >= 0)
    with pytest.raises(RsvError, match="threshold"):
        coupling_from_pressure(p, 2000.0, 250.0)


def _down_pose(x, y, z, roll_rad=0.0):
    """X_NP looking down -N z (P x = N x), rolled about P x."""
    R = RotationMatrix(np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]]))
    return RigidTransform(R @ RotationMatrix.MakeXRotation(roll_rad), [x, y, z]).GetAsMatrix4()


def test_column_indentation_is_the_depth_below_the_undeformed_skin_along_the_beam():
    neck = NeckGeometry()
    cfg = ProbeConfig()
    face_z = neck.semi_axis_z_m - 0.003  # face centre 3 mm below the apex
    d = column_indentation(_down_pose(0.0, 0.0, face_z), neck, cfg)
    # Looking straight down, the beam at lateral N y = -col_y meets the skin at skin_z(y).
    y_N = -column_lateral_m(cfg)
    assert np.allclose(d, np.maximum(neck.skin_z(y_N) - face_z, 0.0), atol=1e-12)
    assert d.max() == pytest.approx(0.003, abs=1e-6) and 0.0004 < d.min() < 0.0005  # 2.55 mm sag
    # A lifted face (above the skin) has no indentation; so has one beyond the neck's end.
    assert not column_indentation(_down_pose(0, 0, neck.semi_axis_z_m + 1e-3), neck, cfg).any()
    assert not column_indentation(_down_pose(0.2, 0, face_z), neck, cfg).any()
    # Tilted and off-centre: each pressed column's skin point face - d * beam lies on the skin.
    X = _down_pose(0.01, -0.02, neck.skin_z(-0.02) - 0.002, roll_rad=math.radians(20))
    d = column_indentation(X, neck, cfg)
    face = X[:3, 3] + column_lateral_m(cfg)[:, None] * X[:3, 1]
    skin = face - d[:, None] * X[:3, 2]
    pressed = d > 0
    assert 20 < pressed.sum() < cfg.n_cols  # the tilt lifts one side off
    r = (skin[pressed, 1] / neck.semi_axis_y_m) ** 2 + (skin[pressed, 2] / neck.semi_axis_z_m) ** 2
    assert np.allclose(r, 1.0, atol=1e-9)
    assert not neck.contains(face[~pressed]).any()
    # The voxel surface margin starts pressed columns deeper by m / cos(incidence), never
    # above the face (indentation clipped at 0).
    m = 1.7e-4
    dm = column_indentation(X, neck, cfg, surface_margin_m=m)
    shrink = d[pressed] - dm[pressed]
    clipped = dm[pressed] == 0
    assert 0 < clipped.sum() < 10 and np.allclose(shrink[clipped], d[pressed][clipped])
    assert np.all(shrink[~clipped] >= m - 1e-12) and np.all(shrink <= 2 * m + 1e-12)
    assert np.array_equal(dm[~pressed], d[~pressed])


def _random_patch(rng, n_face=60, n_side=20):
    """Triangles on the face plane (some off the face) and on a side wall, in W = P."""
    v, tris, p = [], [], []
    for k in range(n_face + n_side):
        c = np.array([rng.uniform(-0.025, 0.025), rng.uniform(-0.008, 0.008), 0.0])
        pts = c + rng.normal(0, 0.004, (3, 3)) * [1, 1, 0]
        if k >= n_face:  # a side wall: the plane y = 0.005, off the face plane
            pts = np.column_stack(
                [c[0] + rng.normal(0, 0.003, 3), np.full(3, 0.005), rng.uniform(-0.01, 0, 3)]
            )
        tris.append(np.arange(3) + len(v) * 3)
        v.append(pts)
        p.append(rng.uniform(0, 2e4, 3))
    return ContactPatch(np.vstack(v), np.concatenate(p), np.array(tris))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_compiled_face_pressure_profile_equals_the_numpy_reference(seed):
    patch = _random_patch(np.random.default_rng(seed))
    X_WP = RigidTransform(RotationMatrix.MakeZRotation(0.3), [0.001, -0.002, 0.0])
    patch_W = ContactPatch(
        patch.vertices_W @ X_WP.rotation().matrix().T + X_WP.translation(),
        patch.pressures,
        patch.triangles,
    )
    kw = dict(face_width_m=0.038, face_thickness_m=0.01, n_elements=192)
    ref = contact_analysis.face_pressure_profile(patch_W, X_WP, **kw)
    fast = face_pressure_profile(patch_W, X_WP, **kw)
    assert np.count_nonzero(ref) > 50
    assert np.array_equal(fast, ref)
    empty = face_pressure_profile(ContactPatch.empty(), X_WP, **kw)
    assert empty.shape == (192,) and not empty.any()


def test_probe_overrides_from_the_scenario():
    cfg = probe_config_from_overrides({"gain_db": -20, "n_elements": 128.0})
    assert cfg.gain_db == -20.0 and cfg.n_elements == 128 and isinstance(cfg.n_elements, int)
    with pytest.raises(RsvError, match="not a scalar ProbeConfig field"):
        probe_config_from_overrides({"gian_db": 1})
    with pytest.raises(RsvError, match="integer"):
        probe_config_from_overrides({"n_elements": 12.5})
    with pytest.raises(DefinitionError, match="gian_db"):
        load_scenario(data="ultrasound: {probe: {gian_db: -20}}")
    with pytest.raises(DefinitionError, match="rate_hz"):
        load_scenario(data="ultrasound: {rate_hz: 0}")
    s = load_scenario(data="ultrasound: {rate_hz: 10, probe: {gain_db: -20}}")
    assert s.ultrasound == SimUltrasound(rate_hz=10.0, probe={"gain_db": -20.0})
    assert load_scenario().ultrasound is None  # imaging is off unless asked for


# -- the system ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def phantom():
    return load_scenario_phantom("cirs074")


@pytest.fixture(scope="module")
def imager(phantom):
    return PhantomImager.make(phantom, seed=3)


def _system(imager, **kw):
    return UltrasoundImageSynthesizer(
        imager,
        X_WN=RigidTransform(),
        probe_geometry_id=GeometryId.get_new_id(),
        face_thickness_m=0.01,
        **kw,
    )


def _run(system, X_NP, t=1e-4):
    """Fix the inputs (no contact), simulate to ``t``, return the system's context."""
    ctx = system.CreateDefaultContext()
    system.GetInputPort("probe.pose_true").FixValue(ctx, RigidTransform(X_NP))
    system.GetInputPort("contact_results").FixValue(ctx, AbstractValue.Make(ContactResults()))
    sim = Simulator(system, ctx)
    sim.AdvanceTo(t)
    return sim.get_context()


def test_ports_and_outputs_before_the_first_frame(imager):
    system = _system(imager)
    names = {system.get_output_port(i).get_name() for i in range(system.num_output_ports())}
    inputs = {system.get_input_port(i).get_name() for i in range(system.num_input_ports())}
    assert names == OUTPUTS and inputs == {"probe.pose_true", "contact_results"}
    ctx = system.CreateDefaultContext()
    assert system.GetOutputPort("us.image_time").Eval(ctx)[0] == -1.0
    img = system.GetOutputPort("us.image").Eval(ctx)
    assert img.shape == (900, 254) and img.dtype == np.uint8 and not img.any()
    assert system.GetOutputPort("us.coupling").Eval(ctx).shape == (192,)
    with pytest.raises(RsvError, match="period"):
        _system(imager, period_s=0.0)


def test_off_phantom_pose_gives_a_dark_image_and_no_error(imager):
    system = _system(imager)
    ctx = _run(system, _down_pose(0.5, 0.3, 0.4))
    img = system.GetOutputPort("us.image").Eval(ctx)
    assert system.GetOutputPort("us.image_time").Eval(ctx)[0] == 0.0
    assert img.mean() < 1.0 and np.percentile(img, 99.9) < 30
    assert not system.GetOutputPort("us.label_truth").Eval(ctx).any()  # all outside
    assert not system.GetOutputPort("us.coupling").Eval(ctx).any()


def test_without_contact_the_pressed_probe_sees_tissue_labels_but_no_echo(imager, phantom):
    system = _system(imager)
    X = skin_pose_N(phantom, press_m=0.003)
    ctx = _run(system, X)
    labels = system.GetOutputPort("us.label_truth").Eval(ctx)
    assert np.mean(labels > 0) > 0.99  # tissue under the whole face
    assert system.GetOutputPort("us.image").Eval(ctx).mean() < 1.0  # uncoupled: dark


def test_label_truth_equals_the_label_volume_at_the_pixel_centres(imager, phantom):
    # With the speed-of-sound depth remapping off, us.label_truth is exactly the label volume's
    # nearest voxel at the undeformed pixel centres (probe.pixel_points_N with the indentation
    # the synthesizer used); against the continuous phantom it differs only by voxelization.
    no_sos = dataclasses.replace(imager, config=ProbeConfig(model_speed_of_sound=False))
    system = _system(no_sos)
    X = skin_pose_N(phantom, press_m=0.003, tilt_deg=8.0)
    labels = system.GetOutputPort("us.label_truth").Eval(_run(system, X))
    points = pixel_points_N(X, no_sos.config, no_sos.indentation(X))
    assert np.array_equal(labels, no_sos.sampler(points))
    agree = np.mean(labels == phantom.labels_at(points))
    assert agree > 0.99, agree
    assert len(np.unique(labels)) >= 6  # skin, fat, muscle, thyroid, trachea wall and air, ...


def test_same_seed_same_frame_and_rate_from_the_scenario(imager, phantom):
    s = load_scenario(data="random_seed: 7\nultrasound: {rate_hz: 20}")
    system = make_synthesizer(
        s.ultrasound,
        phantom=s.load_phantom(),
        X_WN=s.X_WN(),
        probe_geometry_id=GeometryId.get_new_id(),
        face_thickness_m=s.probe.face_thickness_m,
        random_seed=s.random_seed,
    )
    assert system.imager.seed == 7
    X = (s.neck.X_WN.GetDeterministicValue() @ RigidTransform(skin_pose_N(phantom))).GetAsMatrix4()
    ctx = _run(system, X, t=0.12)
    assert system.GetOutputPort("us.image_time").Eval(ctx)[0] == pytest.approx(0.1)
    a = imager.frame_on_skin(skin_pose_N(phantom, press_m=0.003))
    b = imager.frame_on_skin(skin_pose_N(phantom, press_m=0.003))
    other = dataclasses.replace(imager, seed=4).frame_on_skin(skin_pose_N(phantom, press_m=0.003))
    assert np.array_equal(a.image, b.image) and not np.array_equal(a.image, other.image)
    assert a.image.mean() > 20  # coupled and pressed: tissue echoes


def test_image_columns_parameter_synthesizes_only_those_columns(imager, phantom):
    from rsv_drake.guidance.detectors import shadow_margin_columns

    system = _system(imager)
    X = skin_pose_N(phantom, press_m=0.003, tilt_deg=8.0)
    full_ctx = _run(system, X)
    assert system.image_columns(full_ctx) is None  # the default: every column
    margins = shadow_margin_columns(imager.config.n_cols)
    ctx = system.CreateDefaultContext()
    system.set_image_columns(ctx, margins)
    assert np.array_equal(system.image_columns(ctx), margins)
    system.GetInputPort("probe.pose_true").FixValue(ctx, RigidTransform(X))
    system.GetInputPort("contact_results").FixValue(ctx, AbstractValue.Make(ContactResults()))
    sim = Simulator(system, ctx)
    sim.AdvanceTo(1e-4)
    part = system.GetOutputPort("us.image").Eval(sim.get_context())
    full = system.GetOutputPort("us.image").Eval(full_ctx)
    assert np.array_equal(part[:, margins], full[:, margins]) and not part[:, ~margins].any()
    assert np.array_equal(
        system.GetOutputPort("us.label_truth").Eval(sim.get_context()),
        system.GetOutputPort("us.label_truth").Eval(full_ctx),
    )
    # No column: the labels still whole, the image black, the coupling not computed (NaN).
    none_ctx = system.CreateDefaultContext()
    system.set_image_columns(none_ctx, np.zeros(imager.config.n_cols, bool))
    system.GetInputPort("probe.pose_true").FixValue(none_ctx, RigidTransform(X))
    system.GetInputPort("contact_results").FixValue(none_ctx, AbstractValue.Make(ContactResults()))
    sim = Simulator(system, none_ctx)
    sim.AdvanceTo(1e-4)
    out = sim.get_context()
    assert not system.GetOutputPort("us.image").Eval(out).any()
    assert np.array_equal(
        system.GetOutputPort("us.label_truth").Eval(out),
        system.GetOutputPort("us.label_truth").Eval(full_ctx),
    )
    assert np.isnan(system.GetOutputPort("us.coupling").Eval(out)).all()
    assert np.isfinite(system.GetOutputPort("us.coupling").Eval(full_ctx)).all()
    system.set_image_columns(ctx, None)
    assert system.image_columns(ctx) is None
    with pytest.raises(RsvError, match="one value per image column"):
        system.set_image_columns(ctx, np.ones(10, bool))


# -- rsv image -----------------------------------------------------------------------------------


def test_contact_sheet_layout():
    tiles = [np.full((30, 20), 10 * k, np.uint8) for k in range(5)]
    sheet = contact_sheet(tiles, [f"{k}" for k in range(5)], columns=3)
    assert sheet.shape == (2 * (30 + 18 + 4) + 4, 3 * (20 + 4) + 4)
    assert sheet[4 + 18 + 10, 4 + 24 + 10] == 10  # second tile's interior


def test_cli_one_frame_and_sweep(tmp_path, capsys):
    out = tmp_path / "frame.png"
    rep = tmp_path / "frame.json"
    args = ["image", "--phantom", "cirs074", "--press-mm", "3", "--out", str(out)]
    assert main([*args, "--json", str(rep), "--labels-out", str(tmp_path / "labels.png")]) == 0
    img = cv2.imread(str(out), cv2.IMREAD_GRAYSCALE)
    assert img.shape == (301, 254)  # resampled to square 38/254 mm pixels: 45 mm deep
    report = json.loads(rep.read_text())
    assert report["coupled_elements"] == 192 and report["mean_intensity"] > 20
    assert not report["shadow_left"] and not report["shadow_right"]
    assert cv2.imread(str(tmp_path / "labels.png"), cv2.IMREAD_UNCHANGED).shape == (900, 254)
    sheet = tmp_path / "sweep.png"
    sweep = ["image", "--press-mm", "3", "--sweep-mm", "-20", "20", "--frames", "4"]
    assert main([*sweep, "--columns", "2", "--out", str(sheet)]) == 0
    assert cv2.imread(str(sheet), cv2.IMREAD_GRAYSCALE).shape == (2 * 323 + 4, 2 * 258 + 4)
    assert main(["image", "--out", str(tmp_path / "x.jpg")]) == 2
    assert main(["image", "--y-offset-mm", "90", "--out", str(out)]) == 2
    assert main(["image", "--phantom", "nosuch", "--out", str(out)]) == 2
    assert "unknown phantom" in capsys.readouterr().err
