"""Cached builds and the ``rsv phantom`` command line."""

import json

import numpy as np
import pytest

from rsv_drake.cli import main
from rsv_drake.phantom import THYROID_IDS, TISSUE_IDS, build_phantom, phantom_dir


def test_build_writes_files_and_uses_the_cache(tmp_path):
    r1 = build_phantom("normal_small", voxel_mm=1.0, cache_dir=tmp_path)
    assert not r1.cached
    for p in (r1.label_volume_path, r1.neck_mesh_path, r1.thyroid_mesh_path, r1.summary_path):
        assert p.is_file()
    s = r1.summary
    assert s["thyroid_ml"] == pytest.approx(r1.phantom.ground_truth()["thyroid_ml"])
    assert s["labels"] == TISSUE_IDS
    assert s["contact"]["hydroelastic_modulus_pa"] == pytest.approx(2e5)
    vol = r1.label_volume
    assert vol.count(THYROID_IDS) * vol.voxel_volume_m3 * 1e6 == pytest.approx(
        s["label_grid_thyroid_ml"]
    )
    r2 = build_phantom("normal_small", voxel_mm=1.0, cache_dir=tmp_path)
    assert r2.cached and r2.folder == r1.folder
    assert np.array_equal(r2.label_volume.data, vol.data)
    # The neck OBJ is the closed elliptic cylinder of the definition.
    v = [line for line in r1.neck_mesh_path.read_text().splitlines() if line.startswith("v ")]
    assert len(v) == 128


def test_changed_definition_rebuilds(tmp_path):
    path = tmp_path / "mine.yaml"
    path.write_text(f"base: {phantom_dir() / 'normal_small.yaml'}\n")
    r1 = build_phantom(path, voxel_mm=1.0, cache_dir=tmp_path / "c")
    path.write_text(f"base: {phantom_dir() / 'normal_small.yaml'}\nthyroid: {{scale: 1.05}}\n")
    r2 = build_phantom(path, voxel_mm=1.0, cache_dir=tmp_path / "c")
    assert not r2.cached and r2.folder != r1.folder
    assert r2.summary["thyroid_ml"] > r1.summary["thyroid_ml"]


def test_cli_build_json_and_output(tmp_path, capsys):
    out = tmp_path / "b.json"
    argv = ["phantom", "build", "cirs074", "--voxel-mm", "1.0", "--cache-dir", str(tmp_path)]
    assert main([*argv, "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "right lobe" in text and "total" in text
    data = json.loads(out.read_text())
    assert data["thyroid_ml"] == pytest.approx(29.98, abs=0.05)
    assert set(data["lobes_ml"]) == {"left", "right"}
    assert data["labels"]["thyroid"] == 5
    assert data["label_volume"].endswith(".nrrd")
    assert f"{data['thyroid_ml']:.3f}" in text


def test_cli_bad_definition_exits_2_with_the_field(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        f"base: {phantom_dir() / 'cirs074.yaml'}\nthyroid: {{lobes: {{right: {{width_mm: -4}}}}}}\n"
    )
    assert main(["phantom", "build", str(bad), "--cache-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == ("rsv phantom: error: thyroid.lobes.right.width_mm must be positive, got -4")


def test_cli_show_writes_orthogonal_pngs(tmp_path, capsys):
    assert main(["phantom", "show", "asymmetric", "--out", str(tmp_path), "--pixel-mm", "0.5"]) == 0
    pngs = sorted(p.name for p in tmp_path.glob("*.png"))
    assert pngs == [
        f"asymmetric_{n}.png" for n in ("axial", "coronal", "sagittal_left", "sagittal_right")
    ]
    assert all((tmp_path / p).read_bytes()[:4] == b"\x89PNG" for p in pngs)


def test_cli_list(capsys):
    assert main(["phantom", "list"]) == 0
    out = capsys.readouterr().out
    assert "cirs074" in out and "goitre" in out


@pytest.mark.slow
def test_cirs074_at_0p2_mm(tmp_path):
    """The full-resolution build: cross-checks within 0.5 % and a file with the right grid."""
    r = build_phantom("cirs074", voxel_mm=0.2, cache_dir=tmp_path, mesh_step_mm=0.4)
    s = r.summary
    assert s["shape"] == [800, 602, 502]
    assert s["label_grid_thyroid_ml"] == pytest.approx(s["thyroid_ml"], rel=5e-3)
    assert s["mesh_thyroid_ml"] == pytest.approx(s["thyroid_ml"], rel=5e-3)
    import SimpleITK as sitk

    reader = sitk.ImageFileReader()
    reader.SetFileName(str(r.label_volume_path))
    reader.ReadImageInformation()
    assert np.allclose(reader.GetSpacing(), [0.2, 0.2, 0.2])
    assert np.allclose(reader.GetOrigin(), np.array(s["origin_m"]) * 1e3)
    assert reader.GetSize() == (800, 602, 502)


def test_default_cache_dir_follows_rsv_cache_dir(monkeypatch, tmp_path):
    from rsv_drake.phantom import default_cache_dir

    monkeypatch.setenv("RSV_CACHE_DIR", str(tmp_path))
    assert default_cache_dir() == tmp_path / "phantoms"
    monkeypatch.delenv("RSV_CACHE_DIR")
    assert default_cache_dir().parts[-2:] == (".cache", "phantoms")


def _build_in_worker(cache_dir: str) -> str:
    r = build_phantom("normal_small", voxel_mm=0.5, cache_dir=cache_dir)
    return f"{r.label_volume.count(THYROID_IDS)} {r.cached}"


def test_parallel_workers_share_one_build(tmp_path):
    """Two processes asking for the same uncached build at once both get the whole build.

    A study's process pool does this on a fresh cache; with a shared temporary file name one
    worker's rename used to remove the other's (FileNotFoundError in a scan job)."""
    import multiprocessing as mp

    with mp.get_context("spawn").Pool(2) as pool:
        results = pool.map(_build_in_worker, [str(tmp_path)] * 2)
    counts = {r.split()[0] for r in results}
    assert len(counts) == 1 and int(counts.pop()) > 0
    # one process built, the other waited on the lock and read the cache
    assert sorted(r.split()[1] for r in results) == ["False", "True"]
    assert not list(tmp_path.rglob("*.part*"))
