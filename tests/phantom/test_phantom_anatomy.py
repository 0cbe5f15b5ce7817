"""Anatomy of cirs074 and the variants: placement contract, tissue order, landmarks."""

import numpy as np
import pytest

from rsv_drake.errors import DefinitionError
from rsv_drake.phantom import THYROID_IDS, TISSUE_IDS, load_phantom

T = TISSUE_IDS


@pytest.fixture(scope="module")
def cirs():
    return load_phantom("cirs074")


def _column(ph, x, y, n=4001):
    z = np.linspace(ph.neck.skin_z(y) - 1e-6, ph.neck.skin_z(y) - 0.06, n)
    pts = np.stack([np.full(n, x), np.full(n, y), z], -1)
    return z, ph.labels_at(pts)


def test_neck_section_and_length(cirs):
    assert 2 * cirs.neck.semi_axis_y_m == pytest.approx(0.12)
    assert 2 * cirs.neck.semi_axis_z_m == pytest.approx(0.10)
    assert cirs.neck.length_m >= 0.15


@pytest.mark.parametrize("side, y", [("right", -0.022), ("left", 0.022)])
def test_placement_contract(cirs, side, y):
    c = cirs.lobe_centre_N(side)
    assert abs(c[0]) < 0.003 and abs(c[1] - y) < 0.002
    z, lab = _column(cirs, 0.0, y)
    in_gland = np.isin(lab, THYROID_IDS)
    top = cirs.neck.skin_z(y) - z[in_gland].max()
    bottom = cirs.neck.skin_z(y) - z[in_gland].min()
    assert 0.008 <= top <= 0.012  # anterior surface under the skin
    assert bottom < 0.045  # within the probe's 45 mm depth
    lo, hi = cirs.thyroid_bounds()
    assert cirs.neck.semi_axis_z_m - lo[2] < 0.045


def test_tissue_order_from_the_skin_inward(cirs):
    z, lab = _column(cirs, 0.0, 0.022)
    first = []
    for v in lab:
        if not first or first[-1] != v:
            first.append(int(v))
    names = [k for v in first for k, i in T.items() if i == v]
    # skin (~2 mm), fat, strap muscles, (a thin soft-tissue plane), thyroid: clinical.md
    assert names[:3] == ["skin", "fat", "strap_muscle"]
    assert names[3:5] in (["thyroid", "soft_tissue"], ["soft_tissue", "thyroid"])


def test_landmarks(cirs):
    zt = cirs.trachea_z
    x = 0.005  # through the isthmus
    pts = np.array([[x, 0, zt], [x, 0, zt + 0.009], [x, 0, zt + 0.0105], [x, 0, zt + 0.012]])
    lab = cirs.labels_at(pts)
    # air, cartilage wall, the 1 mm gap, then the isthmus over the trachea
    assert lab.tolist() == [T["trachea_air"], T["cartilage"], T["soft_tissue"], T["thyroid"]]
    d = cirs.definition
    for side in ("left", "right"):
        lobe, car, jug = cirs.lobe_centre_N(side), d.carotids[side], d.jugulars[side]
        z_car = cirs.skin_apex_z - car.centre_depth_m
        assert abs(car.y_m) > abs(lobe[1]) and z_car < lobe[2]  # postero-lateral
        assert abs(jug.y_m) > abs(car.y_m)  # jugular lateral to the carotid
        assert cirs.labels_at(np.array([0.0, car.y_m, z_car])) == T["carotid"]
    ids = np.unique(cirs.labels_at(_grid(cirs, 0.0)))
    for name in (
        "skin",
        "fat",
        "strap_muscle",
        "sternocleidomastoid",
        "thyroid",
        "trachea_air",
        "cartilage",
        "carotid",
        "jugular",
    ):
        assert T[name] in ids
    nodules = np.unique(cirs.labels_at(_lobe_box(cirs)))
    assert T["cyst"] in nodules and T["lesion"] in nodules


def _grid(ph, x, h=5e-4):
    y = np.arange(-ph.neck.semi_axis_y_m - 2e-3, ph.neck.semi_axis_y_m + 2e-3, h)
    z = np.arange(-ph.neck.semi_axis_z_m - 2e-3, ph.neck.semi_axis_z_m + 2e-3, h)
    yy, zz = np.meshgrid(y, z, indexing="ij")
    return np.stack([np.full(yy.shape, x), yy, zz], -1)


def _lobe_box(ph):
    lo, hi = ph.thyroid_bounds()
    g = [np.linspace(lo[i], hi[i], 80) for i in range(3)]
    return np.stack(np.meshgrid(*g, indexing="ij"), -1)


def test_outside_is_zero_and_ids_known(cirs):
    pts = _grid(cirs, 0.01)
    lab = cirs.labels_at(pts)
    assert set(np.unique(lab).tolist()) <= set(T.values())
    outside = ~cirs.neck.contains(pts)
    assert (lab[outside] == 0).all() and (lab[~outside] != 0).all()
    assert cirs.labels_at(np.array([0.09, 0, 0])) == 0  # beyond the neck's length


def test_lobes_are_not_ellipsoids(cirs):
    """Tapered, skewed poles and the trachea carve-out: sections shrink non-elliptically."""
    from rsv_drake.phantom.ground_truth import section_areas

    lobe = cirs.lobes["left"]
    x0, x1 = lobe.x_range
    u = np.array([-0.6, 0.6])
    left, _ = section_areas(cirs, lobe.x0 + u * lobe.half_length)
    assert left[1] > 1.3 * left[0]  # the lower pole is bulkier
    # The medial face is concave: the lobe's ellipse reaches into the disc around the trachea,
    # which is carved out of the gland.
    ang = np.linspace(0, np.pi, 721)
    r = cirs.hug_radius - 2e-4
    ring = np.stack([np.zeros_like(ang), r * np.sin(ang), cirs.trachea_z + r * np.cos(ang)], -1)
    in_ellipse = lobe.contains_ellipse(ring)
    assert in_ellipse.sum() > 20
    assert not np.isin(cirs.labels_at(ring[in_ellipse]), THYROID_IDS).any()


def test_substernal_lobe_passes_under_the_clavicle():
    ph = load_phantom("substernal")
    cl = ph.definition.clavicle
    assert ph.lobe_x_range("right")[1] > cl.x_m
    assert ph.lobe_x_range("left")[1] < cl.x_m - cl.radius_x_m
    c = ph.lobe_centre_N("right")
    z, lab = _column(ph, cl.x_m, c[1])
    first_bone = np.argmax(lab == T["bone"])
    first_gland = np.argmax(np.isin(lab, THYROID_IDS))
    assert lab[first_bone] == T["bone"] and lab[first_gland] == T["thyroid"]
    assert first_bone < first_gland  # the bone lies over the lower pole


def test_contact_defaults(cirs):
    assert cirs.contact.hydroelastic_modulus_pa == pytest.approx(2e5)
    assert cirs.contact.mu_dynamic <= cirs.contact.mu_static


def _variant(tmp_path, text):
    from rsv_drake.phantom import phantom_dir

    path = tmp_path / "v.yaml"
    path.write_text(f"base: {phantom_dir() / 'cirs074.yaml'}\n{text}\n")
    return load_phantom(path)


def test_auto_isthmus_span_follows_moved_lobes(tmp_path):
    moved = (
        "thyroid:\n  isthmus: {span_deg: auto}\n  lobes:\n"
        "    left: {y_mm: 21.5, length_mm: 58}\n    right: {y_mm: -20.5, width_mm: 25}"
    )
    ph = _variant(tmp_path, moved)
    span = np.degrees(ph.isthmus.span)
    assert 40 < span < 120
    for side, cap in ph.isthmus.end_caps(np.linspace(*ph.isthmus.x_range, 12)[1:-1], 5).items():
        assert ph.lobes[side].contains_ellipse(cap).all()


def test_auto_isthmus_span_passes_the_validation_or_says_what_to_change(tmp_path):
    # A draw of normal_small (tilted lobes, a taller isthmus) where the span `auto` chose used
    # to be rejected by the validation's finer check, whose message asked to raise span_deg, a
    # field this file sets to auto. Now the span chosen is one the validation accepts, or the
    # message names the fields to change, and changing them as it says works.
    def variant(height_mm):
        from rsv_drake.phantom import phantom_dir

        path = tmp_path / f"v{height_mm}.yaml"
        path.write_text(
            f"base: {phantom_dir() / 'normal_small.yaml'}\nthyroid:\n"
            f"  isthmus: {{span_deg: auto, x_mm: 0.7, height_mm: {height_mm}}}\n  lobes:\n"
            "    left: {x_mm: -0.6, tilt_deg: 41.8, centre_depth_mm: 26.6, width_mm: 18.5}\n"
            "    right: {x_mm: 2.5, tilt_deg: 23.5, centre_depth_mm: 22.0, width_mm: 21.9}\n"
        )
        return load_phantom(path)

    with pytest.raises(DefinitionError, match="lower thyroid.isthmus.height_mm") as err:
        variant(12.0)
    assert "raise thyroid.isthmus.span_deg" not in str(err.value)
    ph = variant(8.0)
    assert ph.isthmus.cap_outside_lobes(ph.lobes) is None


def test_extra_structures_are_painted(tmp_path):
    ph = _variant(
        tmp_path,
        "extras:\n  - {name: rib, tissue: bone, shape: cylinder, y_mm: -40, centre_depth_mm: 70, "
        "radii_mm: [1, 4, 4]}\n  - {name: node, tissue: jugular, shape: ellipsoid, x_mm: 50, "
        "y_mm: 30, centre_depth_mm: 30, radii_mm: [3, 3, 3]}",
    )
    z0 = ph.skin_apex_z
    pts = np.array(
        [[-0.07, -0.040, z0 - 0.070], [0.05, 0.030, z0 - 0.030], [0.06, 0.030, z0 - 0.030]]
    )
    assert ph.labels_at(pts).tolist() == [T["bone"], T["jugular"], T["soft_tissue"]]
