import hashlib
import zlib

import numpy as np
import pytest

from rsv_drake.errors import FileFormatError
from rsv_drake.reconstruction import Sequence, read_sequence, write_sequence


def _seq(n=4, h=6, w=5, seed=0):
    rng = np.random.default_rng(seed)
    frames = rng.integers(0, 256, (n, h, w), dtype=np.uint8)
    mats = np.tile(np.eye(4), (n, 1, 1))
    mats[:, 0, 3] = np.arange(n) * 0.5
    img = np.tile(np.diag([0.1, 0.2, 1.0, 1.0]), (n, 1, 1))
    return Sequence(
        frames=frames,
        timestamps=np.arange(n) / 30.0,
        transforms={"ProbeToReference": mats, "ImageToProbe": img},
        statuses={"ProbeToReference": np.array([True] * (n - 1) + [False])},
        orientation="MF",
    )


@pytest.mark.parametrize("compress", [True, False])
def test_round_trip(tmp_path, compress):
    seq = _seq()
    path = write_sequence(tmp_path / "a.igs.mha", seq, compress=compress)
    back = read_sequence(path)
    assert np.array_equal(back.frames, seq.frames)
    assert np.allclose(back.timestamps, seq.timestamps, atol=1e-6)
    assert set(back.transforms) == {"ProbeToReference", "ImageToProbe"}
    assert np.allclose(back.transforms["ProbeToReference"], seq.transforms["ProbeToReference"])
    assert back.statuses["ProbeToReference"].tolist() == [True, True, True, False]
    assert back.orientation == "MF"
    text = path.read_bytes().split(b"ElementDataFile = LOCAL\n")[0].decode()
    assert "DimSize = 5 6 4" in text and "Kinds = domain domain list" in text
    assert ("CompressedData = True" in text) == compress


def test_refuses_to_overwrite(tmp_path):
    path = write_sequence(tmp_path / "a.seq.mha", _seq())
    with pytest.raises(FileFormatError, match="exists"):
        write_sequence(path, _seq())


def test_reads_igsio_sweep(shared_dir):
    path = shared_dir / "conformance" / "igsio" / "SpinePhantomFreehand.igs.mha"
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    before = hashlib.sha256(path.read_bytes()).hexdigest()
    seq = read_sequence(path)
    assert seq.frames.shape == (21, 616, 820) and seq.frames.dtype == np.uint8
    assert seq.orientation == "MFA"
    assert {"ProbeToTracker", "ReferenceToTracker", "StylusToTracker"} <= set(seq.transforms)
    assert seq.timestamps[0] == pytest.approx(215.102186)
    assert np.all(np.diff(seq.timestamps) > 0)
    assert seq.transforms["ProbeToTracker"][0, 0, 3] == pytest.approx(172.641)
    assert all(v.all() for v in seq.statuses.values()) and seq.repairs == {}
    assert hashlib.sha256(path.read_bytes()).hexdigest() == before  # input never modified


def _raw_file(tmp_path, seq, compress=False):
    return write_sequence(tmp_path / "x.igs.mha", seq, compress=compress)


def test_truncated_raw(tmp_path):
    p = _raw_file(tmp_path, _seq())
    p.write_bytes(p.read_bytes()[:-7])
    with pytest.raises(FileFormatError, match="truncated"):
        read_sequence(p)


def test_truncated_header(tmp_path):
    p = _raw_file(tmp_path, _seq())
    p.write_bytes(p.read_bytes()[:200])
    with pytest.raises(FileFormatError, match="truncated|no ElementDataFile"):
        read_sequence(p)


def test_dimsize_mismatch_compressed(tmp_path):
    p = _raw_file(tmp_path, _seq(), compress=True)
    p.write_bytes(p.read_bytes().replace(b"DimSize = 5 6 4", b"DimSize = 5 6 3"))
    with pytest.raises(FileFormatError, match="DimSize"):
        read_sequence(p)


def test_corrupt_zlib(tmp_path):
    p = _raw_file(tmp_path, _seq(), compress=True)
    head, data = p.read_bytes().split(b"ElementDataFile = LOCAL\n")
    p.write_bytes(head + b"ElementDataFile = LOCAL\n" + bytes(len(data)))
    with pytest.raises(FileFormatError, match="zlib"):
        read_sequence(p)


def test_bad_transforms_are_counted_invalid(tmp_path):
    seq = _seq(n=5)
    m = seq.transforms["ProbeToReference"]
    m[1, 0, 0] = np.nan
    m[2, :3, :3] *= 1.5  # not a rotation
    p = write_sequence(tmp_path / "b.igs.mha", seq)
    text = p.read_bytes()
    # drop frame 3's transform entirely
    lines = text.split(b"\n")
    lines = [ln for ln in lines if not ln.startswith(b"Seq_Frame0003_ProbeToReferenceTransform =")]
    p.write_bytes(b"\n".join(lines))
    back = read_sequence(p)
    ok = back.statuses["ProbeToReference"]
    assert ok.tolist() == [True, False, False, False, False]
    assert back.repairs == {
        "NaN or infinite transform": 1,
        "non-orthonormal rotation": 1,
        "missing transform": 1,
    }
    # ImageToProbe carries pixel scaling: not flagged
    assert back.statuses["ImageToProbe"].all()


def test_frame_index_beyond_dimsize(tmp_path):
    p = _raw_file(tmp_path, _seq())
    p.write_bytes(p.read_bytes().replace(b"Seq_Frame0003_Timestamp", b"Seq_Frame0009_Timestamp"))
    with pytest.raises(FileFormatError, match="frame 9"):
        read_sequence(p)


@pytest.mark.parametrize("encoding", ["raw", "gzip"])
def test_reads_seq_nrrd(tmp_path, encoding):
    import gzip

    seq = _seq()
    data = seq.frames.tobytes()
    if encoding == "gzip":
        data = gzip.compress(data)
    head = [
        "NRRD0004",
        "type: uint8",
        "dimension: 3",
        "sizes: 5 6 4",
        "kinds: domain domain list",
        f"encoding: {encoding}",
        "UltrasoundImageOrientation:=MF",
    ]
    for i in range(4):
        vals = " ".join(f"{v:g}" for v in seq.transforms["ProbeToReference"][i].ravel())
        head.append(f"Seq_Frame{i:04d}_ProbeToReferenceTransform:={vals}")
        head.append(f"Seq_Frame{i:04d}_ProbeToReferenceTransformStatus:=OK")
        head.append(f"Seq_Frame{i:04d}_Timestamp:={i / 30:.6f}")
    p = tmp_path / "s.seq.nrrd"
    p.write_bytes(("\n".join(head) + "\n\n").encode() + data)
    back = read_sequence(p)
    assert np.array_equal(back.frames, seq.frames)
    assert np.allclose(back.transforms["ProbeToReference"], seq.transforms["ProbeToReference"])
    assert np.allclose(back.timestamps, np.arange(4) / 30, atol=1e-6)


def test_compressed_size_field_truncation(tmp_path):
    p = _raw_file(tmp_path, _seq(), compress=True)
    p.write_bytes(p.read_bytes()[:-3])
    with pytest.raises(FileFormatError, match="truncated|zlib"):
        read_sequence(p)
    assert zlib  # zlib used by the writer under test
