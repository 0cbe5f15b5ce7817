"""PLUS sequence files: read and write tracked ultrasound sweeps.

Formats: MetaImage sequence files (``.igs.mha``, ``.seq.mha``, ``.mha``; raw or zlib-compressed,
``ElementDataFile = LOCAL`` or a detached raw file) read and written; NRRD sequence files
(``.seq.nrrd``, ``.igs.nrrd``, ``.nhdr``; raw or gzip) read. These are the files PLUS and 3D Slicer
(SlicerIGSIO) write and open.

Layout: ``DimSize = W H N`` (columns, rows, frames), first index fastest; also the 4-D form
``W H 1 N`` (``Kinds = domain domain domain list``, 2-D frames in a 3-D domain) and a single frame
``W H``. In memory the frames are ``(N, H, W)`` (frame, row = depth, column = lateral), matching
PLUS's pixel convention (i = column, j = row). Per-frame fields
``Seq_Frame0000_<From>To<To>Transform`` (16 numbers, row-major, mm),
``..._<From>To<To>TransformStatus`` (OK / INVALID), ``..._Timestamp`` (s) and the image status.

Field names: IGSIO's MetaImage writer names the image status ``ImageStatus`` and the orientation
``UltrasoundImageOrientation``; its NRRD writer names them ``Status`` and
``ultrasound image orientation`` (key/value lines ``name:=value``). Both spellings are read in
either format (header names compared without case and spaces).

Image orientation (PLUS's ``US_IMAGE_ORIENTATION``): the first letter says where image x (the
columns) points, M toward the probe's marked side or U toward the unmarked side; the second where
image y (the rows) points, F far (row 0 at the transducer face) or N near; a third letter (A / D,
ascending or descending) orders the slices of 3-D images and changes nothing for 2-D frames.
PLUS holds every B-mode image as MF in memory: the reader flips the pixels from the file's
orientation to MF (U: columns reversed, N: rows reversed), as IGSIO's readers do, so
:attr:`Sequence.frames` are always MF and an Image-to-Probe calibration applies to them unchanged;
the writer flips them back to the orientation asked for. IGSIO's conversion table lists pairs
(UF to MF, MN to MF, ...) and fails on some three-letter ones (UFA to MF); here every B-mode code
converts by its first two letters, which gives IGSIO's result wherever IGSIO has one. RF
orientations (FM, FU, NM, NU: scan lines in rows) and AMF are refused: they are not B-mode frames.

Robustness (a documented, counted skip rather than a crash): a tracked transform that contains NaN,
has a last row other than ``0 0 0 1``, or (for transforms whose source frame is not ``Image``, which
may carry pixel scaling) a rotation that is not orthonormal, has its status set to INVALID; the
reason is counted in :attr:`Sequence.repairs`. Anything that makes the image data unreadable
(truncated file, DimSize not matching the data, bad zlib stream) raises
:class:`~rsv_drake.errors.FileFormatError`. Input files are only ever opened for reading.
"""

from __future__ import annotations

import gzip
import re
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rsv_drake.atomic_files import replaced_on_success
from rsv_drake.errors import FileFormatError, RsvError

_MET_TYPES = {
    "MET_UCHAR": np.uint8,
    "MET_CHAR": np.int8,
    "MET_USHORT": np.uint16,
    "MET_SHORT": np.int16,
    "MET_UINT": np.uint32,
    "MET_INT": np.int32,
    "MET_FLOAT": np.float32,
    "MET_DOUBLE": np.float64,
}
_NRRD_TYPES = {
    "uchar": np.uint8,
    "unsigned char": np.uint8,
    "uint8": np.uint8,
    "uint8_t": np.uint8,
    "signed char": np.int8,
    "int8": np.int8,
    "short": np.int16,
    "int16": np.int16,
    "ushort": np.uint16,
    "unsigned short": np.uint16,
    "uint16": np.uint16,
    "float": np.float32,
    "double": np.float64,
}
_FRAME_KEY = re.compile(r"^Seq_Frame(\d+)_(.+)$")
_TRANSFORM_FIELD = re.compile(r"^(\w+?)Transform$")
_ORTHO_TOL = 1e-3
# per-frame image status: IGSIO's MetaImage writer says ImageStatus, its NRRD writer Status
_IMAGE_STATUS_FIELDS = ("ImageStatus", "Status")

# PLUS's B-mode orientations (igsio US_IMAGE_ORIENTATION); the module docstring says what the
# letters mean. Only the first two letters move pixels of a 2-D frame.
B_MODE_ORIENTATIONS = (
    "MF", "MFA", "MFD", "MN", "MNA", "MND", "UF", "UFA", "UFD", "UN", "UNA", "UND",
)  # fmt: skip
_RF_ORIENTATIONS = ("FM", "FU", "NM", "NU", "AMF")


def parse_orientation(text: str) -> str:
    """A PLUS image orientation code, upper-cased (``"uf"`` -> ``"UF"``).

    Raises:
        RsvError: for RF orientations (FM, FU, NM, NU, AMF) and codes PLUS does not define.
    """
    code = str(text).strip().upper()
    if code in B_MODE_ORIENTATIONS:
        return code
    if code in _RF_ORIENTATIONS:
        raise RsvError(
            f"image orientation {code} orders RF data (scan lines in image rows), not B-mode "
            "frames; use a B-mode orientation: MF, MN, UF or UN (or MFA, UFA, ...)"
        )
    raise RsvError(
        f"image orientation {text!r} is not one PLUS defines; use MF, MN, UF or UN, or a "
        f"three-letter form ({', '.join(o for o in B_MODE_ORIENTATIONS if len(o) == 3)})"
    )


def orientation_flips(orientation: str) -> tuple[bool, bool]:
    """(columns reversed, rows reversed) between ``orientation`` and PLUS's MF."""
    code = parse_orientation(orientation)
    return code[0] == "U", code[1] == "N"


def convert_orientation(frames: np.ndarray, source: str, target: str = "MF") -> np.ndarray:
    """Frames ``(N, H, W)`` (or one ``(H, W)`` frame) stored in orientation ``source``, re-stored
    in ``target``: columns reversed where the first letters differ (M / U), rows where the second
    letters differ (F / N), as PLUS converts between a file's orientation and its MF memory."""
    fx0, fy0 = orientation_flips(source)
    fx1, fy1 = orientation_flips(target)
    out = np.asarray(frames)
    if fx0 != fx1:
        out = out[..., ::-1]
    if fy0 != fy1:
        out = out[..., ::-1, :]
    return np.ascontiguousarray(out)


def _norm_key(key: str) -> str:
    return key.replace(" ", "").replace("_", "").lower()


def _header_value(header: dict[str, str], name: str) -> str | None:
    """A global header field by name, compared without case, spaces and underscores (IGSIO's
    MetaImage ``UltrasoundImageOrientation`` is its NRRD ``ultrasound image orientation``)."""
    want = _norm_key(name)
    for key, value in header.items():
        if _norm_key(key) == want:
            return value
    return None


def _frame_layout(path, sizes: list[int], kinds: list[str] | None, name: str) -> list[int]:
    """(W, H, N) of a sequence whose axes have ``sizes`` and ``kinds`` (domain / list / time).

    Accepts 2-D frames as ``W H N`` (domain domain list), ``W H 1 N`` (domain domain domain
    list, the 4-D form) and one frame ``W H`` (or ``W H 1``)."""
    if kinds is None:  # as IGSIO: without Kinds the last of three or more axes is the frame list
        kinds = ["domain"] * len(sizes)
        if len(sizes) >= 3:
            kinds[-1] = "list"
    kinds = [k.lower() for k in kinds]
    if len(kinds) != len(sizes):
        raise FileFormatError(
            f"{path}: {name} has {len(sizes)} sizes but the kinds name {len(kinds)} axes "
            f"({' '.join(kinds)}); the header is inconsistent"
        )
    if "vector" in kinds or "rgb-color" in kinds:
        raise FileFormatError(
            f"{path}: pixels have several components ({name} {' '.join(map(str, sizes))}, "
            f"kinds {' '.join(kinds)}); only grey images are read: convert to one channel"
        )
    domains = [s for s, k in zip(sizes, kinds, strict=True) if k == "domain"]
    lists = [s for s, k in zip(sizes, kinds, strict=True) if k in ("list", "time")]
    other = sorted({k for k in kinds if k not in ("domain", "list", "time")})
    if other or len(lists) > 1 or (lists and kinds[-1] not in ("list", "time")):
        raise FileFormatError(
            f"{path}: axes of kinds {' '.join(kinds)} are not a sequence of frames "
            "(expected domain domain [domain] list)"
        )
    if len(domains) == 3 and domains[2] != 1:
        what = "3-D frames" if lists else "a 3-D volume, not a sequence of frames"
        raise FileFormatError(
            f"{path}: {name} {' '.join(map(str, sizes))} holds {what} ({domains[2]} slices); "
            "only sequences of 2-D frames are read (read volumes with rsv volume)"
        )
    if len(domains) not in (2, 3):
        raise FileFormatError(
            f"{path}: {name} {' '.join(map(str, sizes))} has {len(domains)} spatial axes; "
            "a frame has 2"
        )
    return [domains[0], domains[1], lists[0] if lists else 1]


@dataclass
class Sequence:
    """A tracked ultrasound sweep.

    Attributes:
        frames: (N, H, W) image data (rows = depth, columns = lateral), usually uint8, always in
            PLUS's MF orientation (columns toward the probe's marked side, row 0 at the face),
            whatever orientation the file stored them in.
        timestamps: (N,) seconds.
        transforms: ``"ProbeToTracker"`` (without the ``Transform`` suffix) -> (N, 4, 4) mm.
        statuses: same keys -> (N,) bool, True where the transform is OK.
        image_status: (N,) bool, True where the frame's image status (``ImageStatus`` or
            ``Status``) is OK (or absent).
        orientation: the orientation the file stored the pixels in (``UltrasoundImageOrientation``,
            e.g. ``"MF"``, ``"MFA"``, ``"UF"``; ``"MF"`` when absent), and the one
            :func:`write_sequence` stores them in unless told otherwise.
        spacing: ElementSpacing (x, y, z) as written in the file.
        header: the global header fields (strings), in file order, without per-frame fields.
        frame_fields: per-frame fields other than transforms, statuses, timestamps, image status:
            field name -> list of N strings (or None where absent).
        repairs: reason -> count of transform values the reader marked INVALID.
    """

    frames: np.ndarray
    timestamps: np.ndarray
    transforms: dict[str, np.ndarray] = field(default_factory=dict)
    statuses: dict[str, np.ndarray] = field(default_factory=dict)
    image_status: np.ndarray | None = None
    orientation: str = "MF"
    spacing: tuple[float, float, float] = (1.0, 1.0, 1.0)
    header: dict[str, str] = field(default_factory=dict)
    frame_fields: dict[str, list] = field(default_factory=dict)
    repairs: dict[str, int] = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return int(self.frames.shape[0])

    def __post_init__(self) -> None:
        n = self.frames.shape[0]
        self.timestamps = np.asarray(self.timestamps, dtype=float).reshape(n)
        if self.image_status is None:
            self.image_status = np.ones(n, dtype=bool)
        for name, mats in self.transforms.items():
            mats = np.asarray(mats, dtype=float)
            if mats.shape != (n, 4, 4):
                raise FileFormatError(
                    f"transform {name}: expected shape ({n}, 4, 4), got {mats.shape}; "
                    "give one 4x4 matrix per frame"
                )
            self.transforms[name] = mats
            if name not in self.statuses:
                self.statuses[name] = np.ones(n, dtype=bool)


# ----------------------------------------------------------------------------------------------
# reading


def read_sequence(path: str | Path) -> Sequence:
    """Read a PLUS sequence file (``.mha`` / ``.igs.mha`` / ``.seq.mha`` / ``.seq.nrrd``).

    Raises:
        FileFormatError: unreadable, truncated or inconsistent files.
    """
    path = Path(path)
    try:
        blob = path.read_bytes()
    except OSError as exc:
        raise FileFormatError(f"cannot read sequence file {path}: {exc.strerror}") from exc
    if blob[:4] == b"NRRD":
        return _read_nrrd(path, blob)
    return _read_metaimage(path, blob)


def _split_header(path: Path, blob: bytes, terminator) -> tuple[list[tuple[str, str]], int]:
    fields: list[tuple[str, str]] = []
    pos = 0
    while True:
        end = blob.find(b"\n", pos)
        if end < 0:
            raise FileFormatError(
                f"{path}: header ends before the image data (no ElementDataFile line): "
                "the file is truncated or not a MetaImage sequence"
            )
        line = blob[pos:end].decode("latin-1").rstrip("\r")
        pos = end + 1
        done, item = terminator(line)
        if item is not None:
            fields.append(item)
        if done:
            return fields, pos
        if pos > 64 * 1024 * 1024:
            raise FileFormatError(f"{path}: header larger than 64 MB; not a sequence file")


def _read_metaimage(path: Path, blob: bytes) -> Sequence:
    def term(line: str):
        if not line.strip():
            return False, None
        if "=" not in line:
            raise FileFormatError(f"{path}: header line without '=': {line[:60]!r}")
        key, _, value = line.partition("=")
        key, value = key.strip(), value.strip()
        return key == "ElementDataFile", (key, value)

    fields, data_start = _split_header(path, blob, term)
    header = dict(fields)
    if header.get("ObjectType", "Image") != "Image":
        raise FileFormatError(f"{path}: ObjectType {header['ObjectType']} is not Image")
    dims = _ints(path, header, "DimSize")
    try:
        ndims = int(header.get("NDims", len(dims)))
    except ValueError:
        raise FileFormatError(f"{path}: NDims = {header['NDims']!r} is not an integer") from None
    if len(dims) != ndims or ndims not in (2, 3, 4):
        raise FileFormatError(
            f"{path}: NDims={ndims} but DimSize has {len(dims)} values (sequences have 2 to 4)"
        )
    kinds = header["Kinds"].split() if header.get("Kinds", "").strip() else None
    dims = _frame_layout(path, dims, kinds, "DimSize")
    etype = header.get("ElementType", "")
    if etype not in _MET_TYPES:
        raise FileFormatError(f"{path}: unsupported ElementType {etype!r}")
    channels = int(header.get("ElementNumberOfChannels", "1"))
    if channels != 1:
        raise FileFormatError(f"{path}: {channels} channels per pixel; only grey images are read")
    dtype = np.dtype(_MET_TYPES[etype])
    if header.get("BinaryDataByteOrderMSB", "False").lower() == "true":
        dtype = dtype.newbyteorder(">")
    compressed = header.get("CompressedData", "False").lower() == "true"
    edf = header["ElementDataFile"]
    if edf == "LOCAL":
        raw = blob[data_start:]
    else:
        external = path.parent / edf
        try:
            raw = external.read_bytes()
        except OSError as exc:
            raise FileFormatError(f"{path}: cannot read ElementDataFile {external}") from exc
    if compressed:
        if "CompressedDataSize" in header:
            size = int(header["CompressedDataSize"])
            if len(raw) < size:
                raise FileFormatError(
                    f"{path}: CompressedDataSize is {size} bytes but only {len(raw)} follow the "
                    "header: the file is truncated"
                )
            raw = raw[:size]
        try:
            raw = zlib.decompress(raw)
        except zlib.error as exc:
            raise FileFormatError(f"{path}: corrupt zlib image data ({exc})") from exc
    pixels = _frames_from_bytes(path, raw, dims, dtype, compressed)
    spacing = tuple((_floats(path, header, "ElementSpacing", [1.0, 1.0, 1.0]) + [1.0] * 3)[:3])
    return _assemble(path, pixels, fields, spacing, header)


def _read_nrrd(path: Path, blob: bytes) -> Sequence:
    def term(line: str):
        if not line.strip():
            return True, None
        if line.startswith("#") or line.startswith("NRRD"):
            return False, None
        if ":=" in line:
            key, _, value = line.partition(":=")
        elif ":" in line:
            key, _, value = line.partition(":")
        else:
            raise FileFormatError(f"{path}: NRRD header line without ':': {line[:60]!r}")
        return False, (key.strip(), value.strip())

    fields, data_start = _split_header(path, blob, term)
    header = dict(fields)
    dims = _ints(path, header, "sizes")
    if "dimension" in header and header["dimension"].strip() != str(len(dims)):
        raise FileFormatError(
            f"{path}: NRRD dimension {header['dimension']} but sizes has {len(dims)} values"
        )
    kinds = header["kinds"].split() if header.get("kinds", "").strip() else None
    dims = _frame_layout(path, dims, kinds, "sizes")
    ntype = header.get("type", "")
    if ntype not in _NRRD_TYPES:
        raise FileFormatError(f"{path}: unsupported NRRD type {ntype!r}")
    dtype = np.dtype(_NRRD_TYPES[ntype])
    if header.get("endian", "little") == "big":
        dtype = dtype.newbyteorder(">")
    encoding = header.get("encoding", "raw")
    raw = blob[data_start:]
    if "data file" in header or "datafile" in header:
        name = header.get("data file", header.get("datafile"))
        try:
            raw = (path.parent / name).read_bytes()
        except OSError as exc:
            raise FileFormatError(f"{path}: cannot read NRRD data file {name}") from exc
    compressed = encoding in ("gzip", "gz")
    if compressed:
        try:
            raw = gzip.decompress(raw)
        except (OSError, EOFError, zlib.error) as exc:
            raise FileFormatError(f"{path}: corrupt gzip image data ({exc})") from exc
    elif encoding != "raw":
        raise FileFormatError(f"{path}: NRRD encoding {encoding!r} is not supported (raw, gzip)")
    pixels = _frames_from_bytes(path, raw, dims, dtype, compressed)
    spacing = (1.0, 1.0, 1.0)
    if "space directions" in header:
        vecs = re.findall(r"\(([^)]*)\)", header["space directions"])
        if len(vecs) >= 2:
            sp = [float(np.linalg.norm([float(v) for v in s.split(",")])) for s in vecs[:2]]
            spacing = (sp[0], sp[1], 1.0)
    return _assemble(path, pixels, fields, spacing, header)


def _frames_from_bytes(path, raw: bytes, dims, dtype, compressed: bool) -> np.ndarray:
    w, h, n = (int(d) for d in dims)
    if min(w, h, n) <= 0:
        raise FileFormatError(f"{path}: DimSize {w} {h} {n} has a non-positive size")
    expected = w * h * n * dtype.itemsize
    if len(raw) < expected:
        what = "decompressed data" if compressed else "data after the header"
        raise FileFormatError(
            f"{path}: DimSize {w} {h} {n} needs {expected} bytes but the {what} has {len(raw)}: "
            "the file is truncated or DimSize is wrong"
        )
    if compressed and len(raw) != expected:
        raise FileFormatError(
            f"{path}: DimSize {w} {h} {n} needs {expected} bytes but the decompressed data has "
            f"{len(raw)}: DimSize does not match the data"
        )
    arr = np.frombuffer(raw, dtype=dtype, count=w * h * n).reshape(n, h, w)
    return arr.astype(dtype.newbyteorder("="), copy=True)


def _assemble(path, pixels, fields, spacing, header_all) -> Sequence:
    n = pixels.shape[0]
    header: dict[str, str] = {}
    per_frame: dict[str, list] = {}
    for key, value in fields:
        m = _FRAME_KEY.match(key)
        if m is None:
            header[key] = value
            continue
        idx = int(m.group(1))
        if idx >= n:
            raise FileFormatError(
                f"{path}: field {key} names frame {idx} but DimSize has only {n} frames"
            )
        per_frame.setdefault(m.group(2), [None] * n)[idx] = value
    timestamps = np.full(n, np.nan)
    if "Timestamp" in per_frame:
        for i, v in enumerate(per_frame.pop("Timestamp")):
            if v is not None:
                timestamps[i] = _float_or_nan(v)
    image_status = np.ones(n, dtype=bool)
    for key in _IMAGE_STATUS_FIELDS:
        if key in per_frame:
            image_status &= [(v or "OK").strip().upper() == "OK" for v in per_frame.pop(key)]
    transforms: dict[str, np.ndarray] = {}
    statuses: dict[str, np.ndarray] = {}
    repairs: dict[str, int] = {}
    for key in list(per_frame):
        m = _TRANSFORM_FIELD.match(key)
        if m is None:
            continue
        name = m.group(1)
        values = per_frame.pop(key)
        status_values = per_frame.pop(key + "Status", [None] * n)
        mats = np.tile(np.eye(4), (n, 1, 1))
        ok = np.ones(n, dtype=bool)
        for i, v in enumerate(values):
            st = (status_values[i] or "OK").strip().upper()
            if v is None:
                ok[i] = False
                repairs["missing transform"] = repairs.get("missing transform", 0) + 1
                continue
            nums = [_float_or_nan(x) for x in v.split()]
            if len(nums) != 16:
                raise FileFormatError(
                    f"{path}: Seq_Frame{i:04d}_{key} has {len(nums)} numbers, expected 16"
                )
            mats[i] = np.array(nums).reshape(4, 4)
            ok[i] = st == "OK"
            if ok[i]:
                reason = _transform_problem(name, mats[i])
                if reason:
                    ok[i] = False
                    repairs[reason] = repairs.get(reason, 0) + 1
        transforms[name] = mats
        statuses[name] = ok
    for key in [k for k in per_frame if k.endswith("TransformStatus")]:
        per_frame.pop(key)  # status without a transform: nothing to attach it to
    orientation = _header_value(header_all, "UltrasoundImageOrientation") or "MF"
    try:
        orientation = parse_orientation(orientation)
    except RsvError as exc:
        raise FileFormatError(f"{path}: {exc}") from None
    image_type = (_header_value(header_all, "UltrasoundImageType") or "BRIGHTNESS").strip()
    if image_type.upper().startswith("RF"):
        raise FileFormatError(
            f"{path}: UltrasoundImageType {image_type} holds RF data, not B-mode frames; "
            "export B-mode (BRIGHTNESS) images"
        )
    pixels = convert_orientation(pixels, orientation, "MF")
    seq = Sequence(
        frames=pixels,
        timestamps=timestamps,
        transforms=transforms,
        statuses=statuses,
        image_status=image_status,
        orientation=orientation,
        spacing=tuple(float(s) for s in spacing),
        header=header,
        frame_fields=per_frame,
        repairs=repairs,
    )
    return seq


def _transform_problem(name: str, m: np.ndarray) -> str | None:
    if not np.all(np.isfinite(m)):
        return "NaN or infinite transform"
    if not np.allclose(m[3], [0, 0, 0, 1], atol=1e-6):
        return "last row not 0 0 0 1"
    if not name.startswith("Image"):
        r = m[:3, :3]
        if np.abs(r.T @ r - np.eye(3)).max() > _ORTHO_TOL or np.linalg.det(r) < 0:
            return "non-orthonormal rotation"
    return None


def _float_or_nan(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        return float("nan")


def _ints(path, header, key) -> list[int]:
    if key not in header:
        raise FileFormatError(f"{path}: header has no {key}")
    try:
        return [int(v) for v in header[key].split()]
    except ValueError as exc:
        raise FileFormatError(f"{path}: {key} = {header[key]!r} is not a list of integers") from exc


def _floats(path, header, key, default) -> list[float]:
    if key not in header:
        return list(default)
    try:
        return [float(v) for v in header[key].split()]
    except ValueError as exc:
        raise FileFormatError(f"{path}: {key} = {header[key]!r} is not a list of numbers") from exc


# ----------------------------------------------------------------------------------------------
# writing


def write_sequence(
    path: str | Path, seq: Sequence, compress: bool = True, *, orientation: str | None = None
) -> Path:
    """Write ``seq`` as a PLUS MetaImage sequence file (``.igs.mha`` / ``.seq.mha``).

    The header follows PLUS's own writer (field order, ``Kinds = domain domain list``, per-frame
    fields, ``ElementDataFile = LOCAL`` last), so the file opens in PLUS and 3D Slicer.
    ``orientation``: the orientation to store the (MF) frames in (default ``seq.orientation``);
    the pixels are flipped from MF to it and the field says it, as PLUS writes.
    Refuses to overwrite an existing file.
    """
    path = Path(path)
    orientation = parse_orientation(orientation or seq.orientation or "MF")
    if not (path.name.endswith(".mha")):
        raise FileFormatError(f"{path}: write sequences as .igs.mha or .seq.mha")
    if path.exists():
        raise FileFormatError(f"{path} exists; choose a new name (inputs are never overwritten)")
    frames = np.ascontiguousarray(seq.frames)
    if frames.ndim != 3:
        raise FileFormatError(f"frames must be (N, H, W), got shape {frames.shape}")
    inv = {np.dtype(v): k for k, v in _MET_TYPES.items()}
    dtype = frames.dtype.newbyteorder("=")
    if dtype not in inv:
        raise FileFormatError(f"frame dtype {frames.dtype} has no MetaImage ElementType")
    n, h, w = frames.shape
    frames = convert_orientation(frames, "MF", orientation)
    data = frames.astype(dtype.newbyteorder("<"), copy=False).tobytes()
    if compress:
        data = zlib.compress(data, 6)
    sp = seq.spacing
    lines = [
        "ObjectType = Image",
        "NDims = 3",
        "AnatomicalOrientation = RAI",
        "BinaryData = True",
        "BinaryDataByteOrderMSB = False",
        "CenterOfRotation = 0 0 0",
        f"CompressedData = {'True' if compress else 'False'}",
    ]
    if compress:
        lines.append(f"CompressedDataSize = {len(data)}")
    lines += [
        f"DimSize = {w} {h} {n}",
        "ElementNumberOfChannels = 1",
        f"ElementSpacing = {_num(sp[0])} {_num(sp[1])} {_num(sp[2])}",
        f"ElementType = {inv[dtype]}",
        "Kinds = domain domain list",
        "Offset = 0 0 0",
        "TransformMatrix = 1 0 0 0 1 0 0 0 1",
        f"UltrasoundImageOrientation = {orientation}",
        "UltrasoundImageType = BRIGHTNESS",
    ]
    for i in range(n):
        p = f"Seq_Frame{i:04d}_"
        for name, mats in seq.transforms.items():
            lines.append(f"{p}{name}Transform = " + " ".join(_num(v) for v in mats[i].ravel()))
            status = "OK" if seq.statuses[name][i] else "INVALID"
            lines.append(f"{p}{name}TransformStatus = {status}")
        for key, values in seq.frame_fields.items():
            if values[i] is not None:
                lines.append(f"{p}{key} = {values[i]}")
        ts = seq.timestamps[i]
        lines.append(f"{p}Timestamp = {ts:.6f}" if np.isfinite(ts) else f"{p}Timestamp = 0")
        lines.append(f"{p}ImageStatus = {'OK' if seq.image_status[i] else 'INVALID'}")
    lines.append("ElementDataFile = LOCAL")
    head = ("\n".join(lines) + "\n").encode("latin-1")
    with replaced_on_success(path) as tmp, open(tmp, "wb") as fh:
        fh.write(head)
        fh.write(data)
    return path


def _num(v: float) -> str:
    return f"{float(v):.10g}"
