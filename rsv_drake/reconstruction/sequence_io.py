"""PLUS sequence files: read and write tracked ultrasound sweeps.

Formats: MetaImage sequence files (``.igs.mha``, ``.seq.mha``, ``.mha``; raw or zlib-compressed,
``ElementDataFile = LOCAL`` or a detached raw file) read and written; NRRD sequence files
(``.seq.nrrd``, ``.igs.nrrd``; raw or gzip) read. These are the files PLUS and 3D Slicer
(SlicerIGSIO) write and open.

Layout: ``DimSize = W H N`` (columns, rows, frames), first index fastest. In memory the frames are
``(N, H, W)`` (frame, row = depth, column = lateral), matching PLUS's pixel convention (i = column,
j = row). Per-frame fields ``Seq_Frame0000_<From>To<To>Transform`` (16 numbers, row-major, mm),
``..._<From>To<To>TransformStatus`` (OK / INVALID), ``..._Timestamp`` (s) and ``..._ImageStatus``.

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
from rsv_drake.errors import FileFormatError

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


@dataclass
class Sequence:
    """A tracked ultrasound sweep.

    Attributes:
        frames: (N, H, W) image data (rows = depth, columns = lateral), usually uint8.
        timestamps: (N,) seconds.
        transforms: ``"ProbeToTracker"`` (without the ``Transform`` suffix) -> (N, 4, 4) mm.
        statuses: same keys -> (N,) bool, True where the transform is OK.
        image_status: (N,) bool, True where the frame's ImageStatus is OK (or absent).
        orientation: UltrasoundImageOrientation (e.g. ``"MF"``, ``"MFA"``).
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
    ndims = int(header.get("NDims", len(dims)))
    if len(dims) != ndims or ndims not in (2, 3):
        raise FileFormatError(f"{path}: NDims={ndims} but DimSize has {len(dims)} values")
    if ndims == 2:
        dims = dims + [1]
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
    spacing = tuple(_floats(path, header, "ElementSpacing", [1.0, 1.0, 1.0]) + [1.0])[:3]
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
    if len(dims) == 2:
        dims = dims + [1]
    if len(dims) != 3:
        raise FileFormatError(f"{path}: NRRD sizes must have 2 or 3 values, got {dims}")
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
    header.setdefault("UltrasoundImageOrientation", header.get("UltrasoundImageOrientation", "MF"))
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
    if "ImageStatus" in per_frame:
        image_status = np.array([(v or "OK").upper() == "OK" for v in per_frame.pop("ImageStatus")])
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
    orientation = header_all.get("UltrasoundImageOrientation", "MF")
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


def write_sequence(path: str | Path, seq: Sequence, compress: bool = True) -> Path:
    """Write ``seq`` as a PLUS MetaImage sequence file (``.igs.mha`` / ``.seq.mha``).

    The header follows PLUS's own writer (field order, ``Kinds = domain domain list``, per-frame
    fields, ``ElementDataFile = LOCAL`` last), so the file opens in PLUS and 3D Slicer.
    Refuses to overwrite an existing file.
    """
    path = Path(path)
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
        f"UltrasoundImageOrientation = {seq.orientation or 'MF'}",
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
