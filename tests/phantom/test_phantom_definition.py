"""Definition format: shipped phantoms load; bad definitions name the offending field."""

from pathlib import Path

import pytest

from rsv_drake.errors import DefinitionError
from rsv_drake.phantom import available_phantoms, load_phantom, phantom_dir
from rsv_drake.phantom.definition import load_definition

SHIPPED = ["cirs074", "normal_small", "goitre", "asymmetric", "substernal"]


def _write(tmp_path: Path, text: str, name: str = "p.yaml") -> Path:
    path = tmp_path / name
    base = phantom_dir() / "cirs074.yaml"
    path.write_text(text.replace("BASE", str(base)))
    return path


def test_shipped_phantoms_are_listed_and_load():
    assert set(SHIPPED) <= set(available_phantoms())
    for name in SHIPPED:
        ph = load_phantom(name)
        assert ph.name == name
        assert ph.neck.length_m >= 0.15


def test_load_by_path_equals_load_by_name():
    a = load_phantom("cirs074")
    b = load_phantom(phantom_dir() / "cirs074.yaml")
    assert a.definition_hash == b.definition_hash


def test_hash_follows_the_content_not_the_file(tmp_path):
    a = _write(tmp_path, "base: BASE\nname: v\n", "a.yaml")
    b = _write(tmp_path, "base: BASE\nname: v\n", "b.yaml")
    c = _write(tmp_path, "base: BASE\nname: v\nthyroid: {isthmus: {thickness_mm: 3}}\n", "c.yaml")
    assert load_definition(a).definition_hash == load_definition(b).definition_hash
    assert load_definition(c).definition_hash != load_definition(a).definition_hash


def test_base_merge_overrides_one_field(tmp_path):
    path = _write(tmp_path, "base: BASE\nthyroid: {lobes: {left: {length_mm: 50}}}\n")
    d = load_definition(path)
    assert d.name == "p"
    assert d.thyroid.lobes["left"].length_m == pytest.approx(0.050)
    assert d.thyroid.lobes["right"].length_m == pytest.approx(0.062)
    assert len(d.thyroid.lobes["left"].nodules) == 2


@pytest.mark.parametrize(
    "override, message",
    [
        (
            "thyroid: {lobes: {right: {length_mm: -3}}}",
            "thyroid.lobes.right.length_mm must be positive, got -3",
        ),
        ("neck: {semi_axis_y_mm: 0}", "neck.semi_axis_y_mm must be positive"),
        ("thyroid: {lobes: {left: {lenght_mm: 50}}}", "unknown field thyroid.lobes.left.lenght_mm"),
        (
            "extras: [{tissue: granite, shape: ellipsoid, y_mm: 0, centre_depth_mm: 60, "
            "radii_mm: [3, 3, 3]}]",
            "unknown tissue 'granite'",
        ),
        (
            "thyroid: {lobes: {left: {nodules: [{tissue: carotid, offset_mm: [0, 0, 0], "
            "radii_mm: [2, 2, 2]}]}}}",
            "thyroid.lobes.left.nodules[0].tissue must be 'cyst' or 'lesion'",
        ),
        ("thyroid: {lobes: {left: {y_mm: -22}}}", "thyroid.lobes.left.y_mm must be positive"),
        (
            "thyroid: {lobes: {left: {width_mm: 200}}}",
            "thyroid.lobes.left reaches outside the neck",
        ),
        ("thyroid: {lobes: {left: {length_mm: 400}}}", "beyond the neck's length"),
        ("carotids: {left: {y_mm: 24, centre_depth_mm: 26}}", "overlaps carotids.left"),
        ("carotids: {left: {y_mm: 30, centre_depth_mm: 31}}", "overlaps carotids.left"),
        ("jugulars: {y_mm: 36}", "overlap"),
        ("thyroid: {isthmus: {span_deg: 30}}", "thyroid.isthmus does not end inside"),
        (
            "thyroid: {lobes: {right: {nodules: [{tissue: cyst, offset_mm: [0, -9, 0], "
            "radii_mm: [4, 4, 4]}]}}}",
            "thyroid.lobes.right.nodules[0] must lie inside its lobe",
        ),
        ("thyroid: {nodules: maybe}", "thyroid.nodules must be true or false"),
        (
            "thyroid: {lobes: {left: {nodules: [{tissue: cyst, offset_mm: [0, 0, 0], "
            "radii_mm: [3, 3, 3]}, {tissue: lesion, offset_mm: [4, 0, 0], radii_mm: [3, 3, 3]}]}}}",
            "thyroid.lobes.left.nodules[0] and thyroid.lobes.left.nodules[1] overlap",
        ),
        ("trachea: {centre_depth_mm: 95}", "trachea reaches outside the neck"),
        ("thyroid: {lobes: {right: {centre_depth_mm: 5}}}", "reaches outside the neck"),
        ("format: rsv-phantom/9", "format must be"),
        ("contact: {mu_static: 0.1, mu_dynamic: 0.3}", "contact.mu_dynamic"),
    ],
)
def test_bad_definitions_name_the_field(tmp_path, override, message):
    path = _write(tmp_path, f"base: BASE\n{override}\n")
    with pytest.raises(DefinitionError) as info:
        load_phantom(path)
    text = str(info.value)
    assert message in text
    assert "\n" not in text


def test_unknown_name_lists_the_shipped_ones():
    with pytest.raises(DefinitionError, match="unknown phantom 'nope'.*cirs074"):
        load_phantom("nope")


def test_broken_yaml_and_base_cycle(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("neck: [1, 2\n")
    with pytest.raises(DefinitionError, match="not valid YAML"):
        load_phantom(bad)
    (tmp_path / "a.yaml").write_text("base: b\n")
    (tmp_path / "b.yaml").write_text("base: a\n")
    with pytest.raises(DefinitionError, match="include each other"):
        load_phantom(tmp_path / "a.yaml")
