"""Phantoms from label maps (issue 23): export, import, the fitted frame, ground truth, contact.

The sources are made here from cirs074's 0.5 mm label volume, whose continuous ground truth is
known (:mod:`rsv_drake.phantom.ground_truth`):

- our own export (a NIfTI in patient LPS orientation) imported back: the round trip;
- a TotalSegmentator-style folder of binary masks (``body``, ``thyroid_gland``, ``trachea``, the
  vessels, ``sternocleidomastoid_*``, a vertebra), written as NIfTI (RAS on disk) on an oblique
  anisotropic grid (0.8 x 0.8 x 2.5 mm, rotated 10 degrees), with lateral dents that make the neck
  outline non-convex, and without skin, fat or strap muscles (the layer model paints them).
"""

from __future__ import annotations

import numpy as np
import pytest

from rsv_drake.errors import RsvError
from rsv_drake.phantom import build_phantom, load_phantom
from rsv_drake.phantom.imported import ImportedPhantom
from rsv_drake.phantom.importer import R_LPS_N, export_label_volume, import_phantom
from rsv_drake.phantom.labels import TISSUE_IDS
from rsv_drake.phantom.mesh_volume import mesh_volume
from rsv_drake.phantom.outline_neck import (
    OutlineNeck,
    surface_neck_mesh,
    tetrahedral_neck_mesh,
)
from rsv_drake.phantom.synthetic_maps import dented, rotation, write_mask_folder

T = TISSUE_IDS
VOXEL_MM = 0.5
# Dents (centre y, z; radius, m) cut 4 mm deep into cirs074's skin at |y| = 50 mm (skin point
# (50, 27.6) mm, outward normal (0.783, 0.622)), 16 mm wide, lateral to the probe's footprint.
DENTS = ((0.0547, 0.0313, 0.010), (-0.0547, 0.0313, 0.010))


@pytest.fixture(scope="module")
def native(tmp_path_factory):
    """cirs074's phantom and its 0.5 mm build."""
    cache = tmp_path_factory.mktemp("cache")
    return build_phantom("cirs074", VOXEL_MM, cache)


@pytest.fixture(scope="module")
def round_trip(native, tmp_path_factory):
    """cirs074 exported as a NIfTI label map and imported back (0.5 mm grids)."""
    d = tmp_path_factory.mktemp("rt")
    image, labels = export_label_volume(
        native.label_volume, d / "cirs074.nii.gz", acoustics=native.phantom.definition.acoustics
    )
    return import_phantom(image, d / "phantom", labels=labels, voxel_mm=VOXEL_MM), image


@pytest.fixture(scope="module")
def mask_folder(native, tmp_path_factory):
    """A TotalSegmentator-style folder on an oblique 0.8 x 0.8 x 2.5 mm grid (module docstring).

    Returns (folder, the grid's voxel volume in ml, the thyroid mask's voxel count).
    """
    carved = dented(native.label_volume, DENTS)
    folder = tmp_path_factory.mktemp("ts") / "segmentations"
    # An axial CT's axes (LPS, k along S), rotated 10 degrees about an oblique axis.
    made = write_mask_folder(
        carved, folder, spacing_mm=(0.8, 0.8, 2.5), R=rotation([1.0, 1.0, 0.3], 10.0)
    )
    return folder, made["voxel_ml"], made["thyroid_voxels"]


@pytest.fixture(scope="module")
def imported_ts(mask_folder, tmp_path_factory):
    folder, _, _ = mask_folder
    return import_phantom(folder, tmp_path_factory.mktemp("ts_out") / "ts", voxel_mm=VOXEL_MM)


# -- the outline neck -----------------------------------------------------------------------


def _ellipse_outline(ay=0.06, az=0.05, n=64):
    t = np.linspace(-np.pi, np.pi, n, endpoint=False)
    return np.stack([ay * np.cos(t), az * np.sin(t)], axis=1)


def test_outline_neck_matches_the_ellipse_it_approximates():
    poly = _ellipse_outline(n=256)
    neck = OutlineNeck(
        semi_axis_y_m=0.06, semi_axis_z_m=0.05, length_m=0.1, outline_yz=poly, centre_yz=(0, 0)
    )
    ys = np.linspace(-0.05, 0.05, 11)
    exact = 0.05 * np.sqrt(1 - (ys / 0.06) ** 2)
    assert np.allclose(neck.skin_z(ys), exact, atol=5e-5)
    n = neck.skin_normal(np.array([0.0, 0.03]))
    assert np.allclose(n[0], [0, 1], atol=1e-3)
    ref = np.array([0.03 / 0.06**2, exact[8] / 0.05**2])
    assert np.dot(n[1], ref / np.linalg.norm(ref)) > 0.999
    inside = neck.contains(np.array([[0.0, 0.0, 0.049], [0.0, 0.0, 0.051], [0.06, 0.0, 0.0]]))
    assert inside.tolist() == [True, False, False]
    assert np.isnan(neck.skin_z(0.07))


def test_tetrahedral_and_surface_meshes_enclose_the_extruded_outline():
    poly = _ellipse_outline()
    poly[10] *= 0.8  # a dent: a non-convex section
    neck = OutlineNeck(
        semi_axis_y_m=0.06, semi_axis_z_m=0.05, length_m=0.1, outline_yz=poly, centre_yz=(0, 0)
    )
    y, z = neck.outline_yz[:, 0], neck.outline_yz[:, 1]
    area = 0.5 * np.sum(y * np.roll(z, -1) - np.roll(y, -1) * z)
    v, t = tetrahedral_neck_mesh(neck)
    a, b, c, d = (v[t[:, k]] for k in range(4))
    vols = np.einsum("ij,ij->i", np.cross(b - a, c - a), d - a) / 6
    assert vols.min() > 0
    assert vols.sum() == pytest.approx(area * 0.1, rel=1e-9)
    sv, st = surface_neck_mesh(neck)
    assert mesh_volume(sv, st) == pytest.approx(area * 0.1, rel=1e-9)


# -- round trip -----------------------------------------------------------------------------


def test_export_writes_a_patient_oriented_label_map(native, round_trip):
    import SimpleITK as sitk

    _, image = round_trip
    img = sitk.ReadImage(str(image))
    assert np.allclose(np.array(img.GetDirection()).reshape(3, 3), R_LPS_N)
    assert np.allclose(img.GetSpacing(), [VOXEL_MM] * 3)
    # N's origin at the LPS origin; its x (caudal) runs along -S.
    p = img.TransformContinuousIndexToPhysicalPoint([0.0, 0.0, 0.0])
    assert np.allclose(p, R_LPS_N @ native.label_volume.origin_m * 1e3)
    assert (image.parent / "cirs074.labels.yaml").is_file()


def test_round_trip_ground_truth_within_half_a_percent(native, round_trip):
    phantom, _ = round_trip
    truth = native.phantom.ground_truth()
    gt = phantom.ground_truth()
    assert gt["thyroid_ml"] == pytest.approx(truth["thyroid_ml"], rel=0.005)
    for side in ("left", "right"):
        assert gt["lobes_ml"][side] == pytest.approx(truth["lobes_ml"][side], rel=0.005)
        assert gt["mesh_lobes_ml"][side] == pytest.approx(truth["lobes_ml"][side], rel=0.01)
    # The map's own count is the imported truth; the imaging grid resamples it.
    grid_ml = native.summary["label_grid_thyroid_ml"]
    assert gt["thyroid_ml"] == pytest.approx(grid_ml, rel=1e-9)
    assert gt["grid_thyroid_ml"] == pytest.approx(grid_ml, rel=0.002)


def test_round_trip_fits_the_native_frame(native, round_trip):
    phantom, _ = round_trip
    R = np.array(phantom.raw["source"]["frame"]["R_lps_n"])
    assert np.allclose(R, R_LPS_N, atol=1e-3)
    n = phantom.neck
    assert n.semi_axis_y_m == pytest.approx(0.060, abs=0.5e-3)
    assert 2 * n.semi_axis_z_m == pytest.approx(0.100, abs=1e-3)
    assert n.skin_z(0.0) - n.skin_z(0.04) == pytest.approx(
        native.phantom.neck.skin_z(0.0) - native.phantom.neck.skin_z(0.04), abs=0.5e-3
    )
    # Lobe centres: the native reference centres (mid-length, on the centre line lateral of the
    # trachea), in the native frame (the fitted origin sits within a voxel or two of cirs074's).
    o_native = R_LPS_N.T @ np.array(phantom.raw["source"]["frame"]["origin_lps_mm"]) * 1e-3
    assert np.all(np.abs(o_native) < 1e-3)
    for side in ("left", "right"):
        c = phantom.lobe_centre_N(side) + o_native
        assert np.allclose(c, native.phantom.lobe_centre_N(side), atol=0.5e-3)
        x0, x1 = phantom.lobe_x_range(side)
        n0, n1 = native.phantom.lobe_x_range(side)
        assert x1 - x0 == pytest.approx(n1 - n0, abs=1.5e-3)


def test_imported_phantom_loads_everywhere_a_phantom_does(round_trip, tmp_path):
    from rsv_drake.phantom.show import write_slice_pngs
    from rsv_drake.scenario import Scenario

    phantom, _ = round_trip
    # cirs074 is a gel phantom (1540 m/s throughout): the label map carries its acoustics.
    assert phantom.definition.acoustics == load_phantom("cirs074").definition.acoustics
    assert phantom.definition.acoustics["fat"]["speed_of_sound_m_s"] == 1540
    again = load_phantom(phantom.folder)
    assert isinstance(again, ImportedPhantom)
    scenario = Scenario(phantom=str(phantom.folder))
    assert isinstance(scenario.load_phantom(), ImportedPhantom)
    X_WP = scenario.skin_target_pose()
    p_N = scenario.X_WN().inverse() @ X_WP.translation()
    assert p_N[2] == pytest.approx(float(phantom.neck.skin_z(p_N[1])), abs=1e-6)
    result = build_phantom(phantom)
    assert result.label_volume_path == phantom.label_volume_path
    assert result.neck_mesh_path.suffix == ".vtk"
    pngs = write_slice_pngs(phantom, tmp_path, pixel_mm=1.0)
    assert len(pngs) == 4 and all(p.stat().st_size > 1000 for p in pngs)


# -- a TotalSegmentator-style folder on an oblique anisotropic grid ---------------------------


def test_mask_folder_ground_truth(native, mask_folder, imported_ts):
    _, voxel_ml, n_thyroid = mask_folder
    gt = imported_ts.ground_truth()
    truth = native.phantom.ground_truth()
    # The imported truth is the masks' own volume (NIfTI stores the spacing as float32).
    assert gt["thyroid_ml"] == pytest.approx(n_thyroid * voxel_ml, rel=1e-6)
    # Against the continuous gland: nearest-neighbour resampling onto 0.8 x 0.8 x 2.5 mm voxels
    # moves each boundary voxel's centre by up to half a voxel either way; over the ~3000
    # boundary voxels of a lobe these cancel to well under 1 % (measured: see the report), and
    # the midline split adds the fitted axis's error (a fraction of a degree) on the isthmus.
    assert gt["thyroid_ml"] == pytest.approx(truth["thyroid_ml"], rel=0.01)
    for side in ("left", "right"):
        assert gt["lobes_ml"][side] == pytest.approx(truth["lobes_ml"][side], rel=0.02)
        assert gt["mesh_lobes_ml"][side] == pytest.approx(gt["lobes_ml"][side], rel=0.03)
    assert "kidney_left" in imported_ts.raw["source"]["ignored"]


def test_mask_folder_frame_follows_the_trachea(imported_ts):
    R = np.array(imported_ts.raw["source"]["frame"]["R_lps_n"])
    # The phantom's trachea is N's x: the fitted axis is cirs074's, whatever the grid.
    for k in range(3):
        assert np.dot(R[:, k], R_LPS_N[:, k]) > np.cos(np.deg2rad(0.5))


def test_mask_folder_non_convex_outline_and_layers(imported_ts):
    neck = imported_ts.neck
    # The dents: the skin at |y| = 50 mm lies under the ellipse's.
    ellipse_z = 0.05 * np.sqrt(1 - (0.05 / 0.06) ** 2)
    for y in (0.05, -0.05):
        assert neck.skin_z(y) < ellipse_z - 0.0015
    poly = neck.outline_yz
    from scipy.spatial import ConvexHull

    hull = ConvexHull(poly).volume  # the area in 2-D
    y, z = poly[:, 0], poly[:, 1]
    area = 0.5 * np.sum(y * np.roll(z, -1) - np.roll(y, -1) * z)
    assert area < hull * 0.998
    # The layer model: skin on the anterior surface, fat under it, the gland untouched.
    vol = imported_ts.label_volume
    col = vol.sample(
        np.stack([np.zeros(200), np.full(200, 0.021), np.linspace(0.06, 0.0, 200)], -1)
    )
    inside = col[col > 0]
    assert inside[0] == T["skin"]
    assert T["fat"] in inside[:20]
    assert T["thyroid"] in inside
    # The folder's trachea is the whole tube: its outer 2 mm became the cartilage wall.
    wall = imported_ts.raw["layers"]["trachea_wall_voxels"] * (VOXEL_MM * 1e-3) ** 3
    outer = np.pi * ((0.010) ** 2 - (0.008) ** 2) * imported_ts.neck.length_m  # cirs074's wall
    assert wall == pytest.approx(outer, rel=0.15)


# -- errors ---------------------------------------------------------------------------------


def _write_map(path, arr, spacing=(1.0, 1.0, 1.0)):
    import SimpleITK as sitk

    img = sitk.GetImageFromArray(arr.astype(np.uint8))
    img.SetSpacing(spacing)
    sitk.WriteImage(img, str(path))
    return path


def _labels(path, mapping):
    import yaml

    path.write_text(yaml.safe_dump({"labels": mapping}))
    return path


@pytest.mark.parametrize(
    "case, expect",
    [
        ("no_thyroid", "no thyroid"),
        ("no_body", "no body outline"),
        ("too_coarse", "too coarse"),
        ("no_labels", "--labels"),
    ],
)
def test_import_errors_are_one_line(tmp_path, case, expect):
    arr = np.zeros((40, 40, 40), dtype=np.uint8)
    arr[5:35, 5:35, 5:35] = 1  # body
    arr[10:30, 18:22, 18:22] = 2  # trachea (k, j, i)
    arr[12:28, 12:17, 22:28] = 3  # thyroid
    arr[12:28, 23:28, 22:28] = 3
    mapping = {1: "soft_tissue", 2: "trachea_air", 3: "thyroid"}
    spacing = (1.0, 1.0, 1.0)
    if case == "no_thyroid":
        arr[arr == 3] = 1
    elif case == "no_body":
        arr[arr == 1] = 0
        mapping.pop(1)
    elif case == "too_coarse":
        spacing = (1.0, 1.0, 4.0)
    src = _write_map(tmp_path / "map.nrrd", arr, spacing)
    labels = None if case == "no_labels" else _labels(tmp_path / "m.yaml", mapping)
    with pytest.raises(RsvError) as info:
        import_phantom(src, tmp_path / "out", labels=labels, voxel_mm=0.5)
    message = str(info.value)
    assert expect in message
    assert "\n" not in message


# -- contact on the imported non-convex neck --------------------------------------------------


@pytest.mark.slow
def test_contact_force_on_the_imported_neck(imported_ts):
    from rsv_drake.apps.contact_experiment import run_contact_experiment
    from rsv_drake.scenario import Scenario

    scenario = Scenario(phantom=str(imported_ts.folder))
    run = run_contact_experiment(scenario, settle_s=1.5, hold_s=1.0)
    f = run.summary["force_n"]
    assert f["mean"] == pytest.approx(5.0, abs=0.1)
    assert f["rms_error"] <= 0.3


# -- headers: RAS or LPS storage, NIfTI or NRRD; a map that splits the gland ------------------


def _flipped_ras(image):
    """The same physical image stored with its first two index axes reversed, the direction to
    match: the index order of a RAS-stored array."""
    import SimpleITK as sitk

    arr = sitk.GetArrayFromImage(image)[:, ::-1, ::-1]
    out = sitk.GetImageFromArray(np.ascontiguousarray(arr))
    d = np.array(image.GetDirection()).reshape(3, 3)
    size = np.array(image.GetSize())
    new_origin = image.TransformIndexToPhysicalPoint([int(size[0] - 1), int(size[1] - 1), 0])
    d2 = d.copy()
    d2[:, 0] *= -1
    d2[:, 1] *= -1
    out.SetSpacing(image.GetSpacing())
    out.SetDirection(tuple(d2.ravel()))
    out.SetOrigin(new_origin)
    return out


def test_storage_order_and_format_do_not_change_the_import(native, round_trip, tmp_path):
    import SimpleITK as sitk

    phantom, image = round_trip
    labels = image.parent / "cirs074.labels.yaml"
    flipped = tmp_path / "flipped.nrrd"
    sitk.WriteImage(_flipped_ras(sitk.ReadImage(str(image))), str(flipped), useCompression=True)
    other = import_phantom(flipped, tmp_path / "p", labels=labels, voxel_mm=VOXEL_MM)
    a, b = phantom.ground_truth(), other.ground_truth()
    assert b["thyroid_ml"] == pytest.approx(a["thyroid_ml"], rel=1e-9)
    assert b["lobes_ml"]["left"] == pytest.approx(a["lobes_ml"]["left"], rel=1e-9)
    Ra = np.array(phantom.raw["source"]["frame"]["R_lps_n"])
    Rb = np.array(other.raw["source"]["frame"]["R_lps_n"])
    assert np.allclose(Ra, Rb, atol=1e-9)
    # The grid's extent comes from every 2nd body voxel, which the flip picks differently
    # (grid origins differ by under a voxel); the gland on it is the same to 0.2 %.
    assert np.allclose(phantom.label_volume.origin_m, other.label_volume.origin_m, atol=5e-4)
    assert b["grid_thyroid_ml"] == pytest.approx(a["grid_thyroid_ml"], rel=0.002)


def test_a_map_with_left_and_right_lobe_labels_splits_by_them(native, tmp_path):
    vol = native.label_volume
    data = vol.data.copy()
    # Label the gland's left side 20 (patient left, N's y > 2 mm) and the rest 21: the split
    # follows the labels, not the midline.
    ys = vol.centres(1)
    gland = np.isin(data, [T["thyroid"], T["cyst"], T["lesion"]])
    left = gland & (ys[None, :, None] > 0.002)
    data[left] = 20
    data[gland & ~left] = 21
    split = type(vol)(data=data, spacing_m=vol.spacing_m, origin_m=vol.origin_m)
    image, labels = export_label_volume(split, tmp_path / "split.nii.gz")
    import yaml

    mapping = yaml.safe_load(labels.read_text())["labels"]
    mapping.update({20: "thyroid_left", 21: "thyroid_right"})
    labels.write_text(yaml.safe_dump({"labels": mapping}))
    ph = import_phantom(image, tmp_path / "p", labels=labels, voxel_mm=VOXEL_MM)
    gt = ph.ground_truth()
    voxel_ml = float(np.prod(vol.spacing_m)) * 1e6
    assert gt["split"].startswith("map labels")
    assert gt["lobes_ml"]["left"] == pytest.approx(left.sum() * voxel_ml, rel=1e-6)
    assert gt["lobes_ml"]["right"] == pytest.approx((gland & ~left).sum() * voxel_ml, rel=1e-6)
    assert ph.label_volume.count([T["thyroid"]]) > 0


# -- the command line -------------------------------------------------------------------------


def test_export_and_import_commands(tmp_path, capsys):
    from rsv_drake.cli import main

    out = tmp_path / "normal_small.nii.gz"
    cache = str(tmp_path / "cache")
    assert (
        main(
            [
                "phantom",
                "export",
                "normal_small",
                "--out",
                str(out),
                "--voxel-mm",
                "0.5",
                "--cache-dir",
                cache,
            ]
        )
        == 0
    )
    labels = tmp_path / "normal_small.labels.yaml"
    assert labels.is_file()
    folder = tmp_path / "ns"
    summary = tmp_path / "ns.json"
    args = [
        "phantom",
        "import",
        str(out),
        "--labels",
        str(labels),
        "--out",
        str(folder),
        "--voxel-mm",
        "0.5",
        "--json",
        str(summary),
    ]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "ground-truth thyroid volume" in printed
    import json

    gt = json.loads(summary.read_text())
    truth = load_phantom("normal_small").ground_truth()
    assert gt["thyroid_ml"] == pytest.approx(truth["thyroid_ml"], rel=0.005)
    # Without --labels (and no sidecar) a multi-label map is refused with one line, exit 2.
    bare = tmp_path / "bare.nii.gz"
    out.rename(bare)
    assert main(["phantom", "import", str(bare), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("rsv phantom: error:") and "--labels" in err[-1]
