import json

import numpy as np
import pytest

from rsv_drake.cli import build_parser, main
from rsv_drake.reconstruction import Sequence, read_volume, write_sequence
from rsv_drake.reconstruction.synthetic import linear_sweep


def _sweep_file(tmp_path):
    n, h, w = 12, 40, 30
    frames = np.full((n, h, w), 90, dtype=np.uint8)
    probe = linear_sweep(n, 0.5, (1.0, 1.0))  # rigid ProbeToReference
    image_to_probe = np.diag([0.25, 0.25, 1.0, 1.0])
    seq = Sequence(
        frames=frames,
        timestamps=np.arange(n) / 30.0,
        transforms={
            "ProbeToReference": probe,
            "ImageToProbe": np.repeat(image_to_probe[None], n, 0),
        },
        statuses={"ProbeToReference": np.array([True] * (n - 1) + [False])},
    )
    return write_sequence(tmp_path / "sweep.igs.mha", seq)


def test_compound_volume_and_dose(tmp_path, capsys):
    sweep = _sweep_file(tmp_path)
    out = tmp_path / "vol.nrrd"
    rc = main(
        [
            "compound",
            str(sweep),
            "--spacing",
            "0.5",
            "--fill-holes",
            "stick",
            "--out",
            str(out),
            "--json",
            str(tmp_path / "c.json"),
        ]
    )
    assert rc == 0
    info = json.loads((tmp_path / "c.json").read_text())
    assert info["frames_used"] == 11 and info["frames_skipped"] == 1
    assert info["skipped_by_reason"]["invalid transform"] == 1
    vol = read_volume(out)
    assert vol.grid.shape_xyz == (11, 16, 21)  # 5 mm sweep, 7.5 mm wide, 10 mm deep
    assert np.all(vol.data[vol.data > 0] == 90)
    # labels: threshold the compounded volume and count
    rc = main(["volume", str(out), "--json", str(tmp_path / "v.json")])
    assert rc == 0
    v = json.loads((tmp_path / "v.json").read_text())
    assert v["volume_ml"] == pytest.approx(11 * 16 * 21 * 0.125 / 1000)
    rc = main(
        [
            "dose",
            "--volume-ml",
            "28.57",
            "--dose-gy",
            "150",
            "--uptake-percent",
            "50",
            "--teff-days",
            "5.5",
            "--json",
            str(tmp_path / "d.json"),
        ]
    )
    assert rc == 0
    d = json.loads((tmp_path / "d.json").read_text())
    assert d["activity_mbq"] == pytest.approx(403.7, abs=0.3) and d["units"] == "MBq"
    assert "MBq" in capsys.readouterr().out


def test_compound_with_plus_config_matches_reference(tmp_path, shared_dir):
    d = shared_dir / "conformance" / "igsio"
    if not d.is_dir():
        pytest.skip(f"{d} is absent")
    out = tmp_path / "late.mha"
    rc = main(
        [
            "compound",
            str(d / "SpinePhantomFreehand.igs.mha"),
            "--plus-config",
            str(d / "Config_VolumeReconstruction_SonixRP_TRUS_D70mm_NN_LATE.xml"),
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    ours = read_volume(out)
    ref = read_volume(d / "VolumeReconstructorTestNNLATEvolumeRef.mha")
    assert ours.grid.shape_xyz == ref.grid.shape_xyz
    assert np.abs(ours.data.astype(int) - ref.data.astype(int)).max() <= 2


def test_corrupt_sweep_exits_2_without_traceback(tmp_path, capsys):
    bad = tmp_path / "bad.igs.mha"
    bad.write_bytes(
        b"ObjectType = Image\nNDims = 3\nDimSize = 10 10 10\n"
        b"ElementType = MET_UCHAR\nElementDataFile = LOCAL\n" + bytes(50)
    )
    before = bad.read_bytes()
    assert main(["compound", str(bad), "--out", str(tmp_path / "o.nrrd")]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("rsv compound: error:") and "truncated" in err
    assert bad.read_bytes() == before


def test_compound_refuses_existing_output(tmp_path, capsys):
    sweep = _sweep_file(tmp_path)
    assert main(["compound", str(sweep), "--out", str(sweep)]) == 2
    assert "exists" in capsys.readouterr().err


def test_missing_calibration_is_a_clear_error(tmp_path, capsys):
    n = 3
    seq = Sequence(
        frames=np.zeros((n, 4, 4), np.uint8),
        timestamps=np.arange(n) * 1.0,
        transforms={"ProbeToTracker": np.tile(np.eye(4), (n, 1, 1))},
    )
    sweep = write_sequence(tmp_path / "s.igs.mha", seq)
    assert main(["compound", str(sweep), "--out", str(tmp_path / "o.nrrd")]) == 2
    assert "no chain of transforms from Image to Reference" in capsys.readouterr().err


def test_bench_registry_lists_compound(tmp_path):
    text = build_parser().parse_args(
        ["bench", "compound", "--frames", "3", "--repeats", "1", "--json", str(tmp_path / "b.json")]
    )
    assert text.func(text) == 0
    b = json.loads((tmp_path / "b.json").read_text())
    assert b["seconds"] > 0 and b["frames"] == 3
