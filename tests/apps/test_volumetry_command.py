"""``rsv volumetry`` and ``rsv segment``: recorded sweeps to thyroid volumes, and their one-line
errors."""

import json

import numpy as np
import pytest

from rsv_drake.cli import main
from rsv_drake.reconstruction import Sequence, read_sequence, read_volume, write_sequence
from rsv_drake.reconstruction.lobes import compound_lobes, write_lobe_sweep
from rsv_drake.reconstruction.synthetic import scan_like_lobe_sweep


@pytest.fixture(scope="module")
def scan_sweep(tmp_path_factory):
    """A lobe sweep written as ``rsv scan`` writes DIR/sweeps, and the scan's own lobe volume."""
    sweep, calib = scan_like_lobe_sweep()
    paths = write_lobe_sweep(sweep, calib, tmp_path_factory.mktemp("sweeps"))
    scan = compound_lobes([sweep], calib, spacing_mm=0.3)
    return paths, scan.lobe_ml[0]


def _run(capsys, *argv):
    rc = main([str(a) for a in argv])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_volumetry_with_the_scans_mask_sweep(scan_sweep, tmp_path, capsys):
    """On the sweeps a scan writes, the volume is the scan's: within 0.5 % on PLUS's grid,
    exactly on the lattice; report JSON and Markdown and the NRRD volumes are written."""
    paths, scan_ml = scan_sweep
    common = [paths["bmode"], "--plus-config", paths["config"], "--mask", paths["mask"]]
    rc, out, _ = _run(capsys, "volumetry", *common, "--out", tmp_path / "plus")
    assert rc == 0, out
    rep = json.loads((tmp_path / "plus" / "report.json").read_text())
    assert rep["status"] == "measurement" and rep["volume_ml"] == rep["labelled_volume_ml"]
    diff = rep["volume_ml"] / scan_ml - 1.0
    print(f"volumetry {rep['volume_ml']:.4f} ml vs scan {scan_ml:.4f} ml: {diff:+.3%}")
    assert abs(diff) < 0.005
    assert rep["dropped_components"] == 1 and rep["dropped_ml"] > 0.03
    L, W, D = rep["extents_mm"]
    assert L == pytest.approx(24.0, abs=1.5) and W == pytest.approx(16.0, abs=1.5)
    assert D == pytest.approx(12.0, abs=1.5)
    assert rep["ellipsoid_ml"] == pytest.approx(0.48 * L * W * D / 1000)
    assert rep["frames"] == {
        "total": 81,
        "used": 81,
        "skipped": 0,
        "skipped_by_reason": {"invalid transform": 0, "invalid image": 0},
    }
    md = (tmp_path / "plus" / "report.md").read_text()
    assert f"Thyroid volume: **{rep['volume_ml']:.2f} ml**" in md and "Ellipsoid method" in md
    bmode = read_volume(tmp_path / "plus" / "bmode.nrrd")
    thyroid = read_volume(tmp_path / "plus" / "thyroid.nrrd")
    assert bmode.grid.shape_xyz == thyroid.grid.shape_xyz  # one grid: they overlay
    assert np.allclose(bmode.grid.origin_mm, thyroid.grid.origin_mm)
    assert f"thyroid volume: {rep['volume_ml']:.3f} ml" in out
    rc, out, _ = _run(
        capsys, "volumetry", *common, "--grid", "lattice", "--out", tmp_path / "lattice"
    )
    rep = json.loads((tmp_path / "lattice" / "report.json").read_text())
    assert rc == 0 and rep["volume_ml"] == pytest.approx(scan_ml, abs=1e-12)
    rc, _, err = _run(capsys, "volumetry", *common, "--out", tmp_path / "plus")
    assert rc == 2 and "already holds report.json" in err.strip().splitlines()[-1]


def _drop_last_frame(src, dst):
    seq = read_sequence(src)
    keep = slice(0, seq.n_frames - 1)
    short = Sequence(
        frames=seq.frames[keep],
        timestamps=seq.timestamps[keep],
        transforms={k: v[keep] for k, v in seq.transforms.items()},
        statuses={k: v[keep] for k, v in seq.statuses.items()},
    )
    return write_sequence(dst, short)


def test_one_line_errors(scan_sweep, tmp_path, capsys):
    paths, _ = scan_sweep
    cfg = ["--plus-config", paths["config"]]
    # a mask sweep whose frames do not match
    short = _drop_last_frame(paths["mask"], tmp_path / "short.igs.mha")
    rc, _, err = _run(
        capsys, "volumetry", paths["bmode"], *cfg, "--mask", short, "--out", tmp_path / "a"
    )
    last = err.strip().splitlines()[-1]
    assert rc == 2 and "has 80 frames but" in last and "has 81" in last and "rsv segment" in last
    shifted = tmp_path / "shifted.igs.mha"
    shifted.write_bytes(
        paths["mask"]
        .read_bytes()
        .replace(b"Seq_Frame0004_Timestamp = 10.133333", b"Seq_Frame0004_Timestamp = 10.200000")
    )
    rc, _, err = _run(
        capsys, "volumetry", paths["bmode"], *cfg, "--mask", shifted, "--out", tmp_path / "b"
    )
    assert rc == 2 and "frame 4 of" in err and "10.200000 s" in err
    # missing and corrupt files
    rc, _, err = _run(capsys, "volumetry", tmp_path / "nope.igs.mha", "--out", tmp_path / "c")
    assert rc == 2 and "cannot read sequence file" in err and "No such file" in err
    corrupt = tmp_path / "corrupt.igs.mha"
    corrupt.write_bytes(paths["bmode"].read_bytes()[:5000])
    for cmd in (
        ["volumetry", corrupt, "--out", tmp_path / "d"],
        ["segment", corrupt, "--out", tmp_path / "d.igs.mha"],
    ):
        rc, _, err = _run(capsys, *cmd)
        last = err.strip().splitlines()[-1]
        assert rc == 2 and "truncated" in last and str(corrupt) in last
    # a wrong orientation string
    bad = tmp_path / "bad.igs.mha"
    bad.write_bytes(
        paths["bmode"]
        .read_bytes()
        .replace(b"UltrasoundImageOrientation = MF", b"UltrasoundImageOrientation = MX")
    )
    for cmd in (
        ["volumetry", bad, *cfg, "--out", tmp_path / "e"],
        ["segment", bad, *cfg, "--out", tmp_path / "e.igs.mha"],
        ["compound", bad, *cfg, "--out", tmp_path / "e.nrrd"],
    ):
        rc, _, err = _run(capsys, *cmd)
        last = err.strip().splitlines()[-1]
        assert rc == 2 and "'MX' is not one PLUS defines" in last and "use MF, MN, UF or UN" in last
    # segment: no pixel spacing, an existing output
    rc, _, err = _run(capsys, "segment", paths["bmode"], "--out", tmp_path / "f.igs.mha")
    assert rc == 2 and "gives no pixel spacing" in err and "--plus-config" in err
    rc, _, err = _run(capsys, "segment", paths["bmode"], "--out", paths["mask"])
    assert rc == 2 and "exists" in err
    assert not any((tmp_path / x).exists() for x in "abcde")


@pytest.fixture(scope="module")
def neck_sweep(tmp_path_factory):
    """Five synthesized neck frames of the preset geometry swept 1 mm apart, with their
    Image-to-Probe calibration in a PLUS configuration."""
    from rsv_drake.imaging.probe import ProbeConfig
    from rsv_drake.phantom import load_phantom
    from rsv_drake.reconstruction.lobes import image_to_probe_mm, write_plus_config
    from rsv_drake.segmentation.data import SynthesizedSweepSource

    src = SynthesizedSweepSource([load_phantom("cirs074")])
    frame, _ = src.frame(np.random.default_rng([7, 4]))
    n = 5
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 0, 3] = np.arange(n) * 1.0
    d = tmp_path_factory.mktemp("neck")
    seq = Sequence(
        frames=np.repeat(frame[None], n, 0),
        timestamps=np.arange(n) / 30,
        transforms={"ProbeToReference": poses},
    )
    path = write_sequence(d / "neck_bmode.igs.mha", seq)
    cfg = write_plus_config(image_to_probe_mm(ProbeConfig()), d / "neck_config.xml")
    return path, cfg


@pytest.mark.slow
def test_segment_and_volumetry_of_a_neck_sweep(neck_sweep, tmp_path, capsys):
    """rsv segment writes a label sweep with the sweep's transforms and timestamps; rsv
    volumetry segments the same way and calls the result a measurement (every frame inside the
    training domain)."""
    path, cfg = neck_sweep
    masks = tmp_path / "masks.igs.mha"
    rc, out, _ = _run(
        capsys, "segment", path, "--plus-config", cfg, "--out", masks, "--json", tmp_path / "s.json"
    )
    assert rc == 0 and "0.0 % of frames outside the training domain" in out
    seq, m = read_sequence(path), read_sequence(masks)
    assert m.frames.shape == seq.frames.shape and set(np.unique(m.frames)) == {0, 1}
    assert np.array_equal(m.timestamps, seq.timestamps)
    assert np.allclose(m.transforms["ProbeToReference"], seq.transforms["ProbeToReference"])
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["frames_with_thyroid"] == 5 and s["by_status"] == {"segmented": 5}
    assert max(f["domain_distance"] for f in s["per_frame"]) <= s["domain_threshold"]
    rc, out, _ = _run(capsys, "volumetry", path, "--plus-config", cfg, "--out", tmp_path / "v")
    rep = json.loads((tmp_path / "v" / "report.json").read_text())
    assert rc == 0 and rep["status"] == "measurement" and rep["volume_ml"] > 0.05
    assert rep["segmentation"]["out_of_domain_fraction"] == 0.0
    assert (tmp_path / "v" / "masks.igs.mha").is_file()
    # the same masks given as a mask sweep: the same volume
    rc, _, _ = _run(
        capsys, "volumetry", path, "--plus-config", cfg, "--mask", masks, "--out", tmp_path / "w"
    )
    again = json.loads((tmp_path / "w" / "report.json").read_text())
    assert rc == 0 and again["volume_ml"] == pytest.approx(rep["volume_ml"], abs=1e-12)


@pytest.mark.slow
def test_volumetry_of_the_igsio_spine_sweep_is_not_a_measurement(shared_dir, tmp_path, capsys):
    """A spine phantom holds no thyroid: its 70 mm wide frames are segmented in three 38 mm
    windows, every one lies far outside the training domain, no mask is kept, and the report
    says the result is not a measurement (with what the network would have marked)."""
    d = shared_dir / "conformance" / "igsio"
    if not d.is_dir():
        pytest.skip(f"{d} is absent: IGSIO conformance data not available")
    cfg = d / "Config_VolumeReconstruction_SpinePhantom_NN_MEAN.xml"
    sweep = d / "SpinePhantomFreehand.igs.mha"
    rc, out, _ = _run(capsys, "volumetry", sweep, "--plus-config", cfg, "--out", tmp_path / "v")
    assert rc == 0
    rep = json.loads((tmp_path / "v" / "report.json").read_text())
    assert rep["status"] == "not a measurement" and rep["volume_ml"] is None
    seg = rep["segmentation"]
    assert seg["out_of_domain_fraction"] == 1.0 and seg["by_status"] == {"out of domain": 21}
    assert seg["plan"]["lateral"] == "tiled" and seg["plan"]["windows"] == 3
    assert seg["domain_distance_median"] > 3 * seg["domain_threshold"]
    assert seg["network_px_out_of_domain_mean"] > 1000  # what the network would have marked
    assert rep["labelled_volume_ml"] == 0.0
    assert "thyroid volume: not a measurement" in out
    assert "100 % of the frames lie outside the segmenter's training domain" in out
    md = (tmp_path / "v" / "report.md").read_text()
    assert "**not a measurement**" in md and "## Warnings" in md
