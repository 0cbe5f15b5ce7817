"""Ground-truth volumes: targets per variant, and cross-checks against independent methods."""

import numpy as np
import pytest

from rsv_drake.phantom import THYROID_IDS, build_label_volume, load_phantom
from rsv_drake.phantom.ground_truth import section_areas, slice_area_raster
from rsv_drake.phantom.mesh_volume import marching_tetrahedra, mesh_volume

VARIANTS = ["cirs074", "normal_small", "goitre", "asymmetric", "substernal"]


@pytest.fixture(scope="module")
def phantoms():
    return {name: load_phantom(name) for name in VARIANTS}


def test_variant_volumes_hit_their_targets(phantoms):
    gt = {n: p.ground_truth() for n, p in phantoms.items()}
    assert gt["cirs074"]["thyroid_ml"] == pytest.approx(30.0, abs=0.5)  # CT: 30.01 ml
    assert gt["normal_small"]["thyroid_ml"] == pytest.approx(12.0, abs=1.0)
    assert gt["goitre"]["thyroid_ml"] == pytest.approx(60.0, abs=4.0)
    a = gt["asymmetric"]["lobes_ml"]
    assert a["left"] / a["right"] == pytest.approx(1.5, abs=0.02)
    for g in gt.values():
        assert g["lobes_ml"]["left"] + g["lobes_ml"]["right"] == pytest.approx(g["thyroid_ml"])
        assert 0 < g["isthmus_ml"] < 0.2 * g["thyroid_ml"]


def test_symmetric_phantom_has_equal_lobes(phantoms):
    lobes = phantoms["cirs074"].ground_truth()["lobes_ml"]
    assert lobes["left"] == pytest.approx(lobes["right"], rel=1e-9)


def test_section_areas_match_a_fine_2d_raster(phantoms):
    ph = phantoms["cirs074"]
    for x in (-0.02, 0.004, 0.025):
        left, right = section_areas(ph, [x])
        raster = slice_area_raster(ph, x, step=2.5e-5)
        assert left[0] + right[0] == pytest.approx(raster, rel=2e-4)


@pytest.mark.parametrize("name", VARIANTS)
def test_ground_truth_matches_label_grid_and_surface_mesh(phantoms, name):
    ph = phantoms[name]
    gt = ph.ground_truth()["thyroid_ml"]
    vol = build_label_volume(ph, voxel_mm=0.4)
    grid_ml = vol.count(THYROID_IDS) * vol.voxel_volume_m3 * 1e6
    assert grid_ml == pytest.approx(gt, rel=5e-3)
    lo, hi = ph.thyroid_bounds()
    verts, tris = marching_tetrahedra(ph.thyroid_implicit, lo, hi, 6e-4)
    assert mesh_volume(verts, tris) * 1e6 == pytest.approx(gt, rel=5e-3)


def test_ground_truth_ignores_the_neck_size_and_nodules(tmp_path):
    from rsv_drake.phantom import phantom_dir

    base = load_phantom("cirs074")
    path = tmp_path / "big.yaml"
    path.write_text(
        f"base: {phantom_dir() / 'cirs074.yaml'}\n"
        "neck: {semi_axis_y_mm: 64, semi_axis_z_mm: 56}\nthyroid: {nodules: false}\n"
    )
    big = load_phantom(path)
    # The anatomy rides with the anterior skin: same gland, 6 mm higher in N.
    assert np.allclose(big.lobe_centre_N("left") - base.lobe_centre_N("left"), [0, 0, 0.006])
    assert big.ground_truth()["thyroid_ml"] == pytest.approx(
        base.ground_truth()["thyroid_ml"], rel=1e-9
    )
    assert not np.isin(big.labels_at(_lobe_points(big)), [6, 7]).any()
    assert np.isin(base.labels_at(_lobe_points(base)), [6, 7]).any()


def _lobe_points(ph):
    lo, hi = ph.thyroid_bounds()
    g = [np.linspace(lo[i], hi[i], n) for i, n in enumerate((120, 120, 40))]
    return np.stack(np.meshgrid(*g, indexing="ij"), -1)


def test_lobe_scale_scales_the_lobe_volume(tmp_path):
    from rsv_drake.phantom import phantom_dir

    path = tmp_path / "s.yaml"
    path.write_text(f"base: {phantom_dir() / 'cirs074.yaml'}\nthyroid: {{scale: 1.1}}\n")
    ratio = load_phantom(path).ground_truth()["thyroid_ml"] / 29.985
    # Sizes scale by 1.1 (volume 1.331); the trachea carve-out does not scale, so a bit more.
    assert 1.30 < ratio < 1.40
