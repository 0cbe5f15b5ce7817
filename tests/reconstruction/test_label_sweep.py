"""Label sweeps (thyroid masks) compounded from files: majority vote, largest body, both grids,
and ``rsv compound --labels``, against what the scan computes from the same sweep."""

import json

import numpy as np
import pytest

from rsv_drake.cli import main
from rsv_drake.reconstruction import read_plus_config, read_sequence, read_volume
from rsv_drake.reconstruction.lobes import (
    LABEL_FILL_RADIUS_VOXELS,
    compound_lobes,
    write_lobe_sweep,
)
from rsv_drake.reconstruction.sweep import LABEL_FILL_RADIUS_VOXELS as SWEEP_FILL
from rsv_drake.reconstruction.sweep import compound_label_sweep, sweep_geometry
from rsv_drake.reconstruction.synthetic import scan_like_lobe_sweep

LOBE_ML = 4.0 / 3.0 * np.pi * 12 * 8 * 6 / 1000  # 2.413 ml
BLOB_ML = 4.0 / 3.0 * np.pi * 2.5**3 / 1000  # 0.065 ml


@pytest.fixture(scope="module")
def scan_sweep(tmp_path_factory):
    """A lobe sweep written as a scan writes it, and the scan's own volumes of it."""
    sweep, calib = scan_like_lobe_sweep()
    paths = write_lobe_sweep(sweep, calib, tmp_path_factory.mktemp("sweeps"))
    scan = compound_lobes([sweep], calib, spacing_mm=0.3)
    return paths, scan


def test_same_fill_radius_as_the_scan():
    assert SWEEP_FILL == LABEL_FILL_RADIUS_VOXELS


def test_lattice_grid_gives_the_scans_volume_exactly(scan_sweep):
    paths, scan = scan_sweep
    seq = read_sequence(paths["mask"])
    cfg = read_plus_config(paths["config"])
    vol = compound_label_sweep(seq, cfg, grid="lattice")
    assert vol.grid.shape_xyz == scan.masks[0].grid.shape_xyz
    assert np.allclose(vol.grid.origin_mm, scan.masks[0].grid.origin_mm)
    assert np.array_equal(vol.data, scan.masks[0].data)
    assert vol.info["volume_ml"] == pytest.approx(scan.lobe_ml[0], rel=0, abs=1e-12)
    assert vol.info["dropped_ml"] == pytest.approx(scan.dropped_ml[0], abs=1e-12)


def test_plus_grid_within_half_a_percent_and_blob_dropped(scan_sweep):
    paths, scan = scan_sweep
    seq = read_sequence(paths["mask"])
    cfg = read_plus_config(paths["config"])
    vol = compound_label_sweep(seq, cfg)
    g = sweep_geometry(seq, cfg)
    assert vol.grid.shape_xyz == g.grid.shape_xyz and vol.grid.origin_mm == g.grid.origin_mm
    assert vol.info["grid"] == "plus"
    diff = vol.info["volume_ml"] / scan.lobe_ml[0] - 1.0
    print(
        f"PLUS grid {vol.info['volume_ml']:.4f} ml, lattice {scan.lobe_ml[0]:.4f} ml: {diff:+.3%}"
    )
    assert abs(diff) < 0.005
    assert vol.info["volume_ml"] == pytest.approx(LOBE_ML, rel=0.03)
    assert vol.info["dropped_components"] == 1
    assert vol.info["dropped_ml"] == pytest.approx(BLOB_ML, rel=0.3)
    every = compound_label_sweep(seq, cfg, keep_largest_component=False)
    assert every.info["volume_ml"] == pytest.approx(
        vol.info["volume_ml"] + vol.info["dropped_ml"], abs=1e-9
    )


def test_invalid_frames_are_skipped_in_label_sweeps(scan_sweep, tmp_path):
    paths, _ = scan_sweep
    text = paths["mask"].read_bytes()
    text = text.replace(b"Seq_Frame0005_ImageStatus = OK", b"Seq_Frame0005_ImageStatus = INVALID")
    text = text.replace(
        b"Seq_Frame0007_ProbeToReferenceTransformStatus = OK",
        b"Seq_Frame0007_ProbeToReferenceTransformStatus = INVALID",
    )
    p = tmp_path / "m.igs.mha"
    p.write_bytes(text)
    vol = compound_label_sweep(read_sequence(p), read_plus_config(paths["config"]))
    assert vol.info["frames_used"] == 79 and vol.info["frames_skipped"] == 2
    assert vol.info["skipped_by_reason"] == {"invalid transform": 1, "invalid image": 1}


def test_compound_labels_command(scan_sweep, tmp_path, capsys):
    paths, scan = scan_sweep
    out = tmp_path / "thyroid.nrrd"
    js = tmp_path / "c.json"
    rc = main(
        [
            "compound",
            str(paths["mask"]),
            "--labels",
            "--plus-config",
            str(paths["config"]),
            "--out",
            str(out),
            "--json",
            str(js),
        ]
    )
    assert rc == 0
    info = json.loads(js.read_text())
    assert abs(info["volume_ml"] / scan.lobe_ml[0] - 1.0) < 0.005
    assert info["dropped_components"] == 1 and info["dropped_ml"] > 0.03
    line = capsys.readouterr().out
    assert "largest body kept, 1 other bodies of 0.0" in line and "ml dropped" in line
    vol = read_volume(out)
    assert set(np.unique(vol.data)) == {0, 1}
    rc = main(
        [
            "compound",
            str(paths["mask"]),
            "--labels",
            "--grid",
            "lattice",
            "--plus-config",
            str(paths["config"]),
            "--out",
            str(tmp_path / "lattice.nrrd"),
            "--json",
            str(js),
        ]
    )
    assert rc == 0
    assert json.loads(js.read_text())["volume_ml"] == pytest.approx(scan.lobe_ml[0], abs=1e-12)


def test_compound_labels_refuses_blending_options(scan_sweep, tmp_path, capsys):
    paths, _ = scan_sweep
    rc = main(
        [
            "compound",
            str(paths["mask"]),
            "--labels",
            "--compounding",
            "max",
            "--out",
            str(tmp_path / "x.nrrd"),
        ]
    )
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "--compounding do not apply to --labels" in err and "\n" not in err
    assert not (tmp_path / "x.nrrd").exists()


def test_compound_bmode_on_the_lattice_is_the_scans_bmode(scan_sweep, tmp_path):
    paths, scan = scan_sweep
    out = tmp_path / "bmode.nrrd"
    rc = main(
        [
            "compound",
            str(paths["bmode"]),
            "--plus-config",
            str(paths["config"]),
            "--grid",
            "lattice",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    vol, ref = read_volume(out), scan.bmode[0]
    assert vol.grid.shape_xyz == ref.grid.shape_xyz
    assert np.allclose(vol.grid.origin_mm, ref.grid.origin_mm)
    # the file keeps poses to 10 digits: a pixel on a voxel boundary may round the other way
    assert (vol.data != ref.data).mean() <= 1e-4
