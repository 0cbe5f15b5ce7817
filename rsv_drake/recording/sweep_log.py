"""Crash-safe scan recording: append-only files that survive a crash mid-sweep.

A scan directory holds one append-only file per stream, each a sequence of self-delimiting records
(``<u32 length><u32 crc32><payload>``):

- ``frames.rec``: image frames: JSON header (time, lobe, shape, dtype) + raw image bytes + the
  thyroid mask packed to bits (np.packbits) when present;
- ``poses.rec``: probe poses from the measured joints at the robot rate: time, lobe, X_WP (4x4),
  measured joints, the contact wrench estimate;
- ``events.rec``: guidance and safety events (JSON).

Writers flush to the OS after every record and fsync at most every ``sync_period_s`` of wall time,
so a crash loses at most the last ``sync_period_s`` (default 0.5 s; the requirement is at most one
second). The reader stops at the first incomplete or corrupt record of a stream (a crash can only
truncate the end) and reports how many bytes it ignored; it never modifies the files.
"""

from __future__ import annotations

import json
import os
import struct
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rsv_drake.errors import FileFormatError, RsvError

_HEADER = struct.Struct("<II")
STREAMS = ("frames", "poses", "events")


class _RecordFile:
    def __init__(self, path: Path, sync_period_s: float):
        self._fh = open(path, "ab")  # noqa: SIM115 - kept open for the whole scan
        self._sync_period_s = sync_period_s
        self._last_sync = time.monotonic()

    def append(self, payload: bytes) -> None:
        self._fh.write(_HEADER.pack(len(payload), zlib.crc32(payload)) + payload)
        self._fh.flush()
        now = time.monotonic()
        if now - self._last_sync >= self._sync_period_s:
            os.fsync(self._fh.fileno())
            self._last_sync = now

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._fh.close()


class SweepLogWriter:
    """Appends frames, poses and events to a scan directory (see the module docstring).

    Refuses a directory that already holds a recording, so a user's data is never overwritten.
    Duplicate or out-of-order image times are ignored (a frame grabber or a periodic recorder may
    see the same frame twice) and counted in ``duplicate_frames``.
    """

    def __init__(self, directory: str | Path, *, sync_period_s: float = 0.5):
        if not sync_period_s > 0:  # inf: flushed to the OS per record, synced at close only
            raise RsvError(f"sync_period_s must be positive (s), got {sync_period_s}")
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        existing = [s for s in STREAMS if (self.directory / f"{s}.rec").exists()]
        if existing:
            raise RsvError(
                f"{self.directory} already holds a recording ({existing[0]}.rec): "
                "choose a new output directory"
            )
        self._files = {s: _RecordFile(self.directory / f"{s}.rec", sync_period_s) for s in STREAMS}
        self._last_image_time = -np.inf
        self.duplicate_frames = 0
        self.frames_written = 0

    def add_frame(
        self, time_s: float, lobe: int, image: np.ndarray, mask: np.ndarray | None = None
    ) -> bool:
        """Append one image (and its thyroid mask); returns False for a duplicate time."""
        if not time_s > self._last_image_time:
            self.duplicate_frames += 1
            return False
        image = np.ascontiguousarray(image)
        header = {
            "t": float(time_s),
            "lobe": int(lobe),
            "shape": list(image.shape),
            "dtype": str(image.dtype),
            "mask": mask is not None,
        }
        parts = [image.tobytes()]
        if mask is not None:
            if mask.shape != image.shape[:2]:
                raise RsvError(f"mask shape {mask.shape} does not match image {image.shape}")
            parts.append(np.packbits(np.asarray(mask) != 0).tobytes())
        head = json.dumps(header).encode()
        self._files["frames"].append(struct.pack("<I", len(head)) + head + b"".join(parts))
        self._last_image_time = float(time_s)
        self.frames_written += 1
        return True

    def add_pose(
        self,
        time_s: float,
        lobe: int,
        X_WP: np.ndarray,
        q: np.ndarray,
        wrench: np.ndarray,
        recording: bool,
    ) -> None:
        """Append one probe pose sample (X_WP 4x4 from the measured joints, metres)."""
        values = np.concatenate(
            [
                [time_s, lobe, float(recording)],
                np.asarray(X_WP, float).reshape(16),
                np.asarray(q, float).reshape(-1),
                np.asarray(wrench, float).reshape(6),
            ]
        )
        self._files["poses"].append(struct.pack("<I", values.size) + values.tobytes())

    def add_event(self, time_s: float, kind: str, **detail) -> None:
        payload = json.dumps({"t": float(time_s), "kind": kind, **detail}, default=str)
        self._files["events"].append(payload.encode())

    def close(self) -> None:
        for f in self._files.values():
            f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _read_records(path: Path) -> tuple[list[bytes], int]:
    """All complete records of a stream and the number of trailing bytes ignored."""
    if not path.exists():
        return [], 0
    data = path.read_bytes()
    records, offset = [], 0
    while offset + _HEADER.size <= len(data):
        length, crc = _HEADER.unpack_from(data, offset)
        start = offset + _HEADER.size
        payload = data[start : start + length]
        if len(payload) < length or zlib.crc32(payload) != crc:
            break
        records.append(payload)
        offset = start + length
    return records, len(data) - offset


@dataclass
class SweepLog:
    """A recording loaded back: arrays per stream (times in seconds, poses in metres)."""

    frame_times: np.ndarray
    frame_lobes: np.ndarray
    images: list[np.ndarray]
    masks: list[np.ndarray | None]
    pose_times: np.ndarray
    pose_lobes: np.ndarray
    pose_recording: np.ndarray
    X_WP: np.ndarray  # (n, 4, 4)
    q: np.ndarray  # (n, 7)
    wrench: np.ndarray  # (n, 6)
    events: list[dict]
    ignored_bytes: dict[str, int] = field(default_factory=dict)

    def lobe_frames(self, lobe: int) -> np.ndarray:
        return np.flatnonzero(self.frame_lobes == lobe)


def read_sweep_log(directory: str | Path) -> SweepLog:
    """Load a scan directory written by :class:`SweepLogWriter`, also one cut short by a crash."""
    directory = Path(directory)
    if not directory.is_dir() or not (directory / "frames.rec").exists():
        raise FileFormatError(f"{directory} holds no recording (frames.rec missing)")
    ignored = {}
    frames, ignored["frames"] = _read_records(directory / "frames.rec")
    times, lobes, images, masks = [], [], [], []
    for rec in frames:
        (hlen,) = struct.unpack_from("<I", rec, 0)
        header = json.loads(rec[4 : 4 + hlen])
        shape = tuple(header["shape"])
        dtype = np.dtype(header["dtype"])
        n = int(np.prod(shape)) * dtype.itemsize
        body = rec[4 + hlen :]
        images.append(np.frombuffer(body[:n], dtype=dtype).reshape(shape).copy())
        if header["mask"]:
            bits = np.frombuffer(body[n:], dtype=np.uint8)
            count = shape[0] * shape[1]
            masks.append(np.unpackbits(bits, count=count).reshape(shape[:2]))
        else:
            masks.append(None)
        times.append(header["t"])
        lobes.append(header["lobe"])
    poses, ignored["poses"] = _read_records(directory / "poses.rec")
    rows = []
    for rec in poses:
        (count,) = struct.unpack_from("<I", rec, 0)
        rows.append(np.frombuffer(rec[4:], dtype=np.float64, count=count))
    width = rows[0].size if rows else 3 + 16 + 7 + 6
    P = np.array([r for r in rows if r.size == width]).reshape(-1, width)
    nq = width - 3 - 16 - 6
    events_raw, ignored["events"] = _read_records(directory / "events.rec")
    return SweepLog(
        frame_times=np.array(times, float),
        frame_lobes=np.array(lobes, int),
        images=images,
        masks=masks,
        pose_times=P[:, 0],
        pose_lobes=P[:, 1].astype(int),
        pose_recording=P[:, 2] > 0.5,
        X_WP=P[:, 3:19].reshape(-1, 4, 4),
        q=P[:, 19 : 19 + nq],
        wrench=P[:, 19 + nq :],
        events=[json.loads(e) for e in events_raw],
        ignored_bytes=ignored,
    )
