"""Random adult necks (rsv_drake.phantom.population, ``rsv phantom sample``): reproducible,
valid, across the ranges of issue 22, every stratum populated; span_deg: auto on them."""

import json
import math

import numpy as np
import pytest
import yaml

from rsv_drake.cli import main
from rsv_drake.errors import DefinitionError, RsvError
from rsv_drake.phantom import load_phantom, phantom_dir
from rsv_drake.phantom import population as pop
from rsv_drake.phantom.anatomy import Phantom
from rsv_drake.phantom.definition import parse_definition

SEEDS = (0, 1, 2)
N = 40


@pytest.fixture(scope="module")
def populations():
    # The coarse ground truth (fine=False) keeps 120 necks at about 0.25 s each; acceptance
    # does not depend on it.
    return {seed: pop.sample_population(N, seed, fine=False) for seed in SEEDS}


def test_a_neck_depends_on_its_seed_and_index_only():
    a = pop.sample_population(3, 7, fine=False)
    b = pop.draw_neck(7, 2, fine=False)
    assert a[2].definition == b.definition
    assert a[2].name == b.name == "sample-7-002"
    again = pop.sample_population(2, 7, fine=False)
    assert [k.definition for k in again] == [k.definition for k in a[:2]]
    assert pop.draw_neck(8, 2, fine=False).definition != b.definition


def test_every_drawn_neck_validates_from_its_own_yaml(populations, tmp_path):
    for neck in populations[0]:
        path = tmp_path / f"{neck.name}.yaml"
        path.write_text(pop.definition_yaml(neck, 0))
        ph = load_phantom(path)
        assert ph.name == neck.name
        assert ph.definition.resolved == neck.definition
        # and the mapping itself validates (parse_definition + Phantom's _validate)
        Phantom(parse_definition(yaml.safe_load(path.read_text())))


def test_forty_draws_hold_the_issue_ranges(populations):
    for neck in populations[0]:
        m, gt = neck.measured, neck.ground_truth
        for side, top in m["lobe_top_mm"].items():
            assert 3.0 <= top <= 25.0, (neck.name, side, top)
        assert m["gland_bottom_mm"] <= pop.MAX_BOTTOM_MM
        for lobe in m["lobes"].values():
            assert 35.0 <= lobe["length_mm"] <= 75.0
            assert 12.0 <= lobe["width_mm"] <= 40.0
            assert 10.0 <= lobe["depth_mm"] <= 28.0
            assert lobe["nodules"] <= 3
        lobes = gt["lobes_ml"]
        assert max(lobes.values()) / min(lobes.values()) <= 2.0
        assert 2.0 <= m["skin_fat_mm"] <= 15.0
        assert m["isthmus_thickness_mm"] is None or 1.2 <= m["isthmus_thickness_mm"] <= 8.0
        # Layers fit above the gland: the cover above each lobe top is at most its depth.
        cover = m["skin_fat_mm"] + (m["strap_mm"] or 0.0)
        assert m["gland_top_mm"] >= m["skin_fat_mm"] - pop.LAYER_TOLERANCE_MM
        assert cover <= max(m["lobe_top_mm"].values()) + pop.LAYER_TOLERANCE_MM + 3.0
        # lobe anterolateral to the trachea, medial / anteromedial to the carotid
        d = neck.phantom.definition
        for side in ("left", "right"):
            lobe, car = d.thyroid.lobes[side], d.carotids[side]
            assert abs(lobe.y_m) < abs(car.y_m) and lobe.centre_depth_m < car.centre_depth_m
            assert abs(lobe.y_m) > d.trachea.lumen_radius_m + d.trachea.wall_m
            x0, x1 = neck.phantom.lobe_x_range(side)
            half = d.neck.length_m / 2 - pop.SWEEP_MARGIN_MM * 1e-3
            assert -half <= x0 and x1 <= half
    vols = np.array([k.ground_truth["thyroid_ml"] for k in populations[0]])
    assert 3.0 < vols.min() and vols.max() < 90.0
    assert 10.0 <= np.median(vols) <= 22.0


def test_lobe_tops_are_measured_on_the_built_phantom(populations):
    # The recorded depth is the phantom's: a column of labels through the shallowest lobe
    # point finds thyroid no shallower than it (skin-following depth <= vertical depth).
    from rsv_drake.phantom.labels import THYROID_IDS

    neck = populations[0][0]
    ph = neck.phantom
    for side in ("left", "right"):
        c = ph.lobe_centre_N(side)
        z_skin = float(ph.neck.skin_z(c[1]))
        z = np.linspace(z_skin - 1e-5, z_skin - 0.05, 5001)
        pts = np.stack([np.full(z.size, c[0]), np.full(z.size, c[1]), z], -1)
        inside = np.isin(ph.labels_at(pts), THYROID_IDS)
        first = (z_skin - z[inside].max()) * 1e3
        assert first >= neck.measured["lobe_top_mm"][side] - 0.05


@pytest.mark.parametrize("seed", SEEDS)
def test_every_stratum_appears_in_forty_draws(populations, seed):
    counts = {s: sum(s in k.strata for k in populations[seed]) for s in pop.STRATA}
    assert all(c >= 1 for c in counts.values()), counts
    # and no stratum is the whole population
    assert all(c < N for c in counts.values()), counts


def test_strata_follow_the_documented_thresholds(populations):
    for neck in populations[1]:
        m, total = neck.measured, neck.ground_truth["thyroid_ml"]
        expect = {
            "superficial": m["lobe_top_mm_min"] <= 8.0,
            "wide_lobes": m["lobe_width_mm_max"] >= 30.0,
            "small_gland": total <= 10.0,
            "thick_fat": m["skin_fat_mm"] >= 10.0,
        }
        assert neck.strata == [s for s, on in expect.items() if on]


def test_bad_arguments_are_one_line_errors():
    with pytest.raises(RsvError, match="at least 1"):
        pop.sample_population(0, 1)
    with pytest.raises(RsvError, match="seed"):
        pop.sample_population(2, -1)


def test_cli_writes_the_population_and_refuses_to_overwrite(tmp_path, capsys):
    out = tmp_path / "pop"
    argv = ["phantom", "sample", "--n", "2", "--seed", "3", "--out", str(out)]
    assert main([*argv, "--json", str(tmp_path / "s.json")]) == 0
    text = capsys.readouterr().out
    assert "sample-3-000" in text and "2 necks in" in text and "strata:" in text
    files = sorted(p.name for p in out.iterdir())
    assert files == ["population.json", "sample-3-000.yaml", "sample-3-001.yaml"]
    doc = json.loads((out / "population.json").read_text())
    assert doc["seed"] == 3 and doc["n"] == 2 and set(doc["strata_thresholds"]) == set(pop.STRATA)
    rec = doc["necks"][1]
    assert rec["file"] == "sample-3-001.yaml"
    for key in ("lobe_top_mm", "skin_mm", "fat_mm", "strap_mm", "lobes", "volume_ratio"):
        assert key in rec
    ph = load_phantom(out / rec["file"])
    assert ph.ground_truth()["thyroid_ml"] == pytest.approx(
        rec["ground_truth"]["thyroid_ml"], abs=1e-3
    )
    head = (out / "sample-3-001.yaml").read_text().splitlines()[0]
    assert head.startswith("# Drawn by `rsv phantom sample --seed 3`: neck 1")
    assert json.loads((tmp_path / "s.json").read_text())["summary"]["strata"].keys() == set(
        pop.STRATA
    )

    before = (out / "sample-3-000.yaml").read_text()
    (out / "sample-3-000.yaml").write_text("# the user's own edit\n" + before)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "sample-3-000.yaml already exists" in err[0] and "--force" in err[0]
    assert (out / "sample-3-000.yaml").read_text().startswith("# the user's own edit")

    # A larger population of the same seed starts with the same necks.
    assert main(["phantom", "sample", "--n", "3", "--seed", "3", "--out", str(tmp_path / "b")]) == 0
    assert (tmp_path / "b" / "sample-3-001.yaml").read_text() == (
        out / "sample-3-001.yaml"
    ).read_text()
    assert main([*argv, "--force"]) == 0
    assert (out / "sample-3-000.yaml").read_text() == before


def test_cli_bad_n_exits_2(tmp_path, capsys):
    assert main(["phantom", "sample", "--n", "0", "--out", str(tmp_path / "p")]) == 2
    assert "--n must be at least 1" in capsys.readouterr().err
    assert not (tmp_path / "p").exists()


# ---- span_deg: auto (issue 22 item 7) -------------------------------------------------------


def test_auto_span_on_the_sampled_necks_passes_the_validation(populations):
    spans = []
    for neck in populations[2]:
        ist = neck.phantom.isthmus
        if ist is None:
            continue
        assert ist.auto_span
        assert ist.cap_outside_lobes(neck.phantom.lobes) is None
        spans.append(math.degrees(ist.span))
    assert spans and 20.0 <= min(spans) and max(spans) < 170.0


def test_caps_for_many_angles_are_the_end_caps_of_each():
    ph = load_phantom("cirs074")
    ist = ph.isthmus
    xs = np.linspace(*ist.x_range, 9)[1:-1]
    angles = np.radians([40.0, 72.0, 100.0])
    many = ist._caps_at(angles, xs, 5)
    for k, a in enumerate(angles):
        ist.span = float(a)
        one = ist.end_caps(xs, 5)
        for side in ("left", "right"):
            assert np.array_equal(many[side][k], one[side])


def _cirs_variant(tmp_path, text):
    path = tmp_path / "v.yaml"
    path.write_text(f"base: {phantom_dir() / 'cirs074.yaml'}\n{text}")
    return load_phantom(path)


def test_auto_span_that_cannot_join_the_lobes_names_the_fields_the_file_sets(tmp_path):
    wide = "thyroid:\n  isthmus: {span_deg: auto, thickness_mm: 8}\n"
    apart = "  lobes: {left: {y_mm: 26}, right: {y_mm: -26}}\n"
    with pytest.raises(DefinitionError) as err:
        _cirs_variant(tmp_path, wide + apart)
    msg = str(err.value)
    assert "\n" not in msg and "raise thyroid.isthmus.span_deg" not in msg
    assert "thyroid.isthmus.height_mm or thickness_mm" in msg and "y_mm" in msg
    # Doing as it says works: the lobes toward the trachea.
    near = _cirs_variant(tmp_path, wide + "  lobes: {left: {y_mm: 21}, right: {y_mm: -21}}\n")
    assert near.isthmus.cap_outside_lobes(near.lobes) is None
