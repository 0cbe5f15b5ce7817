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


# --- PLUS image orientations ------------------------------------------------------------------

ALL_ORIENTATIONS = ["MF", "MFA", "MFD", "MN", "MNA", "MND", "UF", "UFA", "UFD", "UN", "UNA", "UND"]


@pytest.mark.parametrize("orientation", ALL_ORIENTATIONS)
def test_written_as_asked_and_read_back_as_mf(tmp_path, orientation):
    seq = _seq()
    p = write_sequence(tmp_path / "o.igs.mha", seq, compress=False, orientation=orientation)
    head, data = p.read_bytes().split(b"ElementDataFile = LOCAL\n")
    assert f"UltrasoundImageOrientation = {orientation}\n".encode() in head
    stored = np.frombuffer(data, np.uint8).reshape(seq.frames.shape)
    expected = seq.frames
    if orientation[0] == "U":  # columns toward the unmarked side
        expected = expected[:, :, ::-1]
    if orientation[1] == "N":  # row 0 farthest from the face
        expected = expected[:, ::-1, :]
    assert np.array_equal(stored, expected)
    back = read_sequence(p)
    assert back.orientation == orientation
    assert np.array_equal(back.frames, seq.frames)  # PLUS's MF in memory
    # the orientation read is the default for writing again: the stored pixels are unchanged
    again = write_sequence(tmp_path / "again.igs.mha", back, compress=False)
    assert again.read_bytes().split(b"ElementDataFile = LOCAL\n")[1] == data


def test_orientation_conversions_between_codes():
    from rsv_drake.reconstruction import convert_orientation

    f = np.arange(6, dtype=np.uint8).reshape(1, 2, 3)
    assert np.array_equal(convert_orientation(f, "UF"), f[:, :, ::-1])
    assert np.array_equal(convert_orientation(f, "MN", "MF"), f[:, ::-1])
    assert np.array_equal(convert_orientation(f, "UN", "MFA"), f[:, ::-1, ::-1])
    assert np.array_equal(convert_orientation(f, "UF", "UN"), f[:, ::-1])
    assert np.array_equal(convert_orientation(f, "mfd", "MFA"), f)  # slice order: 2-D unchanged


@pytest.mark.parametrize(
    "value,match",
    [("XY", "not one PLUS defines"), ("FM", "RF data"), ("MFX", "not one PLUS defines")],
)
def test_bad_orientation_is_one_line(tmp_path, value, match):
    p = write_sequence(tmp_path / "b.igs.mha", _seq(), compress=False)
    blob = p.read_bytes().replace(
        b"UltrasoundImageOrientation = MF\n", f"UltrasoundImageOrientation = {value}\n".encode()
    )
    p.write_bytes(blob)
    with pytest.raises(FileFormatError, match=match) as err:
        read_sequence(p)
    assert "\n" not in str(err.value) and str(p) in str(err.value)
    with pytest.raises(ValueError, match="not one PLUS defines"):
        write_sequence(tmp_path / "c.igs.mha", _seq(), orientation="MX")


def test_metaimage_4d_sizes_and_igsio_nrrd_field_names(tmp_path):
    """A MetaImage sequence with NDims 4 (W H 1 N), IGSIO's NRRD names for the image status and
    orientation, and a per-frame INVALID image status: read as a 2-D sequence, UN flipped to MF,
    the invalid frame flagged."""
    seq = _seq()
    p = write_sequence(tmp_path / "d.igs.mha", seq, compress=False, orientation="UN")
    text = p.read_bytes()
    text = text.replace(b"NDims = 3", b"NDims = 4").replace(
        b"DimSize = 5 6 4", b"DimSize = 5 6 1 4"
    )
    text = text.replace(b"Kinds = domain domain list", b"Kinds = domain domain domain list")
    text = text.replace(b"UltrasoundImageOrientation = UN", b"ultrasound image orientation = UN")
    text = text.replace(b"Seq_Frame0002_ImageStatus = OK", b"Seq_Frame0002_Status = INVALID")
    p.write_bytes(text)
    back = read_sequence(p)
    assert back.frames.shape == (4, 6, 5) and back.orientation == "UN"
    assert np.array_equal(back.frames, seq.frames)
    assert back.image_status.tolist() == [True, True, False, True]


def test_3d_frames_and_volumes_are_refused(tmp_path):
    p = write_sequence(tmp_path / "v.igs.mha", _seq(n=4), compress=False)
    text = p.read_bytes().replace(b"NDims = 3", b"NDims = 4")
    text = text.replace(b"Kinds = domain domain list", b"Kinds = domain domain domain list")
    p.write_bytes(text.replace(b"DimSize = 5 6 4", b"DimSize = 5 3 2 4"))
    with pytest.raises(FileFormatError, match="3-D frames"):
        read_sequence(p)
    p.write_bytes(
        p.read_bytes()
        .replace(b"NDims = 4", b"NDims = 3")
        .replace(b"DimSize = 5 3 2 4", b"DimSize = 5 6 4")
        .replace(b"Kinds = domain domain domain list", b"Kinds = domain domain domain")
    )
    with pytest.raises(FileFormatError, match="3-D volume"):
        read_sequence(p)


def _igsio_nrrd(path, frames_mf, mats, statuses, image_ok, orientation, *, four_d=False):
    """A ``.seq.nrrd`` laid out as IGSIO's vtkIGSIONrrdSequenceIO writes it: the NRRD0004 line and
    its two comment lines, the custom fields in the tracked frame list's (sorted) map order with
    ``sizes`` and ``kinds`` padded to 40 characters, ``ultrasound image orientation:=`` and
    ``ultrasound image type:=`` key/value lines, per frame its fields (sorted) as
    ``Seq_FrameNNNN_<name>:=<value>`` then ``Seq_FrameNNNN_Status:=OK|INVALID``, an empty line,
    and the pixels gzip-compressed (``encoding: gz``) with INVALID frames written blank."""
    import gzip

    n, h, w = frames_mf.shape
    flip_x, flip_y = orientation[0] == "U", orientation[1] == "N"
    stored = frames_mf[:, :: -1 if flip_y else 1, :: -1 if flip_x else 1].copy()
    stored[~np.asarray(image_ok)] = 0
    sizes = f"{w} {h} 1" if four_d else f"{w} {h}"
    kinds = "domain domain domain" if four_d else "domain domain"
    sizes_line = f"sizes: {sizes} "
    sizes_line += " " * (40 - len(sizes_line) - len(str(n))) + str(n)
    kinds_line = f"kinds: {kinds} "
    kinds_line += " " * (40 - len(kinds_line) - len("list")) + "list"
    dirs = "(1,0,0) (0,1,0) (0,0,1) none" if four_d else "(1,0) (0,1) none"
    lines = [
        "NRRD0004",
        "# Complete NRRD file format specification at:",
        "# http://teem.sourceforge.net/nrrd/format.html",
        f"dimension: {4 if four_d else 3}",
        "encoding: gz",
        "endian: little",
        kinds_line,
        sizes_line,
        f"space dimension: {3 if four_d else 2}",
        f"space directions: {dirs}",
        "space origin: (0,0,0)" if four_d else "space origin: (0,0)",
        "type: uint8",
        f"ultrasound image orientation:={orientation}",
        "ultrasound image type:=BRIGHTNESS",
    ]
    for i in range(n):
        p = f"Seq_Frame{i:04d}_"
        lines.append(
            p + "ProbeToReferenceTransform:=" + " ".join(f"{v:g}" for v in mats[i].ravel())
        )
        lines.append(p + f"ProbeToReferenceTransformStatus:={'OK' if statuses[i] else 'INVALID'}")
        lines.append(p + f"Timestamp:={i / 30:.6f}")
        lines.append(p + f"UnfilteredTimestamp:={i / 30 + 1e-3:.6f}")
        lines.append(p + f"Status:={'OK' if image_ok[i] else 'INVALID'}")
    blob = ("\n".join(lines) + "\n\n").encode() + gzip.compress(stored.tobytes())
    path.write_bytes(blob)
    return path


@pytest.mark.parametrize("four_d", [False, True])
def test_reads_igsio_written_seq_nrrd(tmp_path, four_d):
    from rsv_drake.reconstruction import compound_sweep

    seq = _seq(n=6, h=8, w=7)
    mats = seq.transforms["ProbeToReference"]
    tracked = np.array([True, True, False, True, True, True])
    image_ok = np.array([True, True, True, False, True, True])
    p = _igsio_nrrd(tmp_path / "igsio.seq.nrrd", seq.frames, mats, tracked, image_ok, "UF",
                    four_d=four_d)  # fmt: skip
    back = read_sequence(p)
    assert back.orientation == "UF"
    assert back.frames.shape == (6, 8, 7)
    good = image_ok
    assert np.array_equal(back.frames[good], seq.frames[good])  # flipped back to MF
    assert back.image_status.tolist() == image_ok.tolist()
    assert back.statuses["ProbeToReference"].tolist() == tracked.tolist()
    assert np.allclose(back.timestamps, np.arange(6) / 30, atol=1e-6)
    assert "UnfilteredTimestamp" in back.frame_fields and "Status" not in back.frame_fields
    back.transforms["ImageToProbe"] = np.tile(np.diag([0.2, 0.2, 1.0, 1.0]), (6, 1, 1))
    back.statuses["ImageToProbe"] = np.ones(6, bool)
    vol = compound_sweep(back)
    assert vol.info["frames_used"] == 4 and vol.info["frames_skipped"] == 2
    assert vol.info["skipped_by_reason"]["invalid transform"] == 1
    assert vol.info["skipped_by_reason"]["invalid image"] == 1
