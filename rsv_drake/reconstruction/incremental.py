"""``IncrementalCompounder``: a scan's volumes compounded frame by frame while the scan runs.

It is fed the two streams the Recorder writes, as they arrive and each in time order: probe pose
samples (robot time, X_WP in metres) and recorded frames (image time, lobe, B-mode image, thyroid
mask or None). Its volumes are the very ones that
``compound_lobes(lobe_sweeps(read_sweep_log(recording), X_WN), ...)`` computes after the scan, bit
for bit, whatever the interleaving of the two streams:

- poses are expressed in N (mm) and interpolated at the image times by the functions the offline
  path uses (:func:`~rsv_drake.reconstruction.lattice.poses_in_frame_mm`,
  :func:`~rsv_drake.reconstruction.interpolation.interpolate_pose`), whose arithmetic per sample
  does not depend on how many samples are processed at once. A frame waits until a pose sample at
  or after its image time exists: only then are both samples around it known;
- masks are voted (and images pasted) on the lattice of N (:mod:`~rsv_drake.reconstruction.
  lattice`) into a per-lobe accumulator that grows in blocks as the sweep extends (reallocated
  with slack and the votes so far copied at their integer offset, never re-voted); a pixel's
  lattice voxel does not depend on the accumulator's extent, and frames are voted in time order
  as offline, so the votes and the tie-breaking latest labels are the offline ones;
- :meth:`IncrementalCompounder.finish` drops the frames that never got a later pose, crops each
  lobe to the tight lattice box the offline path computes, and finishes with the offline path's
  own functions (majority, hole filling, largest body, exact union).

Running figures (:meth:`~IncrementalCompounder.lobe_volume_ml`,
:meth:`~IncrementalCompounder.volume_ml`) count the majority of the votes so far (the same tie
rule, before hole filling): the vote kernel itself adds the change of each voxel it votes into
to the lobe's count, so a lobe's figure costs no pass over the grid; the overlap of lobes is
counted on demand, on the common part of their boxes, and cached per number of frames inserted.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from rsv_drake.errors import RsvError
from rsv_drake.reconstruction.grid import Grid, Volume, check_memory
from rsv_drake.reconstruction.lobes import (
    LOBE_SIDES,
    ScanVolumes,
    finish_scan,
    lobe_settings,
    require_lobe_frames,
    sweep_fill,
)

# a two-label vote (0 background, 1 thyroid): rows of the counts by label value
_LABEL_IDS = np.array([0, 1], dtype=np.uint8)
_LUT = np.array([0, 1], dtype=np.int64)
_ONE = np.ones(1, dtype=bool)
# accumulators grow on the side that overflows by a quarter of their extent, at least this many
# voxels: a few dozen reallocations over a sweep, buffers at most ~1.25x the box along the sweep
GROW_MIN_VOXELS = 16


@dataclass
class _Frame:
    time: float
    lobe: int
    shape_hw: tuple[int, int]
    image: np.ndarray | None
    mask: np.ndarray | None


class _LobeAccumulator:
    """One lobe's votes (and B-mode paste) on a growing box of the lattice."""

    def __init__(self, side: str, settings, bmode: bool, memory_budget_bytes: float | None):
        self.side = side
        self.settings = settings
        self.bmode = bmode
        self.memory_budget_bytes = memory_budget_bytes
        self.spacing = np.asarray(settings.spacing_mm, dtype=float)
        self.lo: np.ndarray | None = None  # lattice index of the buffer's voxel (0, 0, 0)
        self.grid: Grid | None = None  # the buffer's lattice grid
        self.counts = None  # (2, V) uint16 votes for label 0 and 1
        self.latest = None  # (V,) uint16 label of the last pixel voted
        self.out = None  # (V,) uint8 B-mode MEAN
        self.acc = None  # (V,) uint16 B-mode accumulation
        self.box_lo: np.ndarray | None = None  # tight lattice box of the frames voted
        self.box_hi: np.ndarray | None = None
        self.shape_hw: tuple[int, int] | None = None
        self.frames = 0
        self.dropped = {"outside tracked range": 0, "no mask": 0}
        self.pixels_inserted = 0
        self.overflows = 0
        self._tally = np.zeros(1, dtype=np.int64)  # voxels thyroid wins in the votes so far
        self.times: list[float] = []  # image times of the frames voted
        self.poses: list[np.ndarray] = []  # their probe poses in N (mm)

    def _bytes_per_voxel(self) -> float:
        return 6.0 + (3.0 if self.bmode else 0.0)

    def _ensure(self, flo: np.ndarray, fhi: np.ndarray) -> None:
        """Grow the buffers to hold the lattice box [flo, fhi], copying what they hold."""
        from rsv_drake.reconstruction.lattice import lattice_grid

        if self.lo is None:
            new_lo, new_hi = flo - GROW_MIN_VOXELS, fhi + GROW_MIN_VOXELS
        else:
            hi = self.lo + np.asarray(self.grid.shape_xyz, dtype=np.int64) - 1
            if np.all(flo >= self.lo) and np.all(fhi <= hi):
                return
            grow = np.maximum(GROW_MIN_VOXELS, (hi - self.lo + 1) // 4)
            new_lo = np.where(flo < self.lo, flo - grow, self.lo)
            new_hi = np.where(fhi > hi, fhi + grow, hi)
        grid = lattice_grid(new_lo, new_hi, self.spacing, frame="N")
        check_memory(grid, self._bytes_per_voxel(), self.memory_budget_bytes)
        nx, ny, nz = grid.shape_xyz
        counts = np.zeros((2, nz, ny, nx), dtype=np.uint16)
        latest = np.zeros((nz, ny, nx), dtype=np.uint16)
        out = np.zeros((nz, ny, nx), dtype=np.uint8) if self.bmode else None
        acc = np.zeros((nz, ny, nx), dtype=np.uint16) if self.bmode else None
        if self.lo is not None:
            ox, oy, oz = self.grid.shape_xyz
            i, j, k = (self.lo - new_lo).tolist()
            box = (slice(k, k + oz), slice(j, j + oy), slice(i, i + ox))
            counts[(slice(None), *box)] = self.counts.reshape(2, oz, oy, ox)
            latest[box] = self.latest.reshape(oz, oy, ox)
            if self.bmode:
                out[box] = self.out.reshape(oz, oy, ox)
                acc[box] = self.acc.reshape(oz, oy, ox)
        self.lo, self.grid = np.asarray(new_lo, dtype=np.int64), grid
        self.counts, self.latest = counts.reshape(2, -1), latest.reshape(-1)
        if self.bmode:
            self.out, self.acc = out.reshape(-1), acc.reshape(-1)

    def add(self, X_NP_mm: np.ndarray, mats: np.ndarray, frame: _Frame) -> None:
        """Vote one frame's mask (and paste its image) with its pose in N and its pixel ->
        lattice matrix."""
        from rsv_drake.reconstruction.compounding import paste_into, vote_into
        from rsv_drake.reconstruction.lattice import frame_lattice_boxes

        if self.shape_hw is None:
            self.shape_hw = frame.shape_hw
        elif frame.shape_hw != self.shape_hw:
            raise RsvError(
                f"the {self.side} lobe's frames changed size ({self.shape_hw} -> "
                f"{frame.shape_hw}): one sweep needs one image size"
            )
        flo, fhi = frame_lattice_boxes(mats, frame.shape_hw)
        flo, fhi = flo[0], fhi[0]
        self._ensure(flo, fhi)
        vote_into(
            frame.mask[None],
            _LUT,
            mats,
            self.lo,
            _ONE,
            self.settings,
            self.counts,
            self.latest,
            self.grid,
            self._tally,
        )
        if self.bmode:
            inserted, overflow = paste_into(
                frame.image[None],
                mats,
                self.lo,
                _ONE,
                self.settings,
                self.out,
                self.acc,
                self.grid,
            )
            self.pixels_inserted += inserted
            self.overflows += overflow
        if self.box_lo is None:
            self.box_lo, self.box_hi = flo.copy(), fhi.copy()
        else:
            np.minimum(self.box_lo, flo, out=self.box_lo)
            np.maximum(self.box_hi, fhi, out=self.box_hi)
        self.frames += 1
        self.times.append(frame.time)
        self.poses.append(X_NP_mm)

    @property
    def thyroid_voxels(self) -> int:
        """Voxels where thyroid wins the votes so far (majority, ties to the latest pixel)."""
        return int(self._tally[0])

    def _views(self) -> tuple[np.ndarray, np.ndarray]:
        nx, ny, nz = self.grid.shape_xyz
        return self.counts.reshape(2, nz, ny, nx), self.latest.reshape(nz, ny, nx)

    def thyroid_mask(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Where thyroid wins the votes so far, on the lattice box [lo, hi] (inside the box of
        the frames voted): a (nz, ny, nx) bool array."""
        from rsv_drake.reconstruction import kernels

        nx, ny, nz = (hi - lo + 1).tolist()
        out = np.zeros((nz, ny, nx), dtype=np.bool_)
        counts4, latest3 = self._views()
        kernels.majority_mask_box(counts4, latest3, lo - self.lo, hi - self.lo, out)
        return out

    def finish(self, fill_radius_voxels: float) -> tuple[Volume | None, Volume]:
        """The lobe's B-mode and mask volumes on its tight lattice box, the mask's holes filled
        within ``fill_radius_voxels``."""
        from rsv_drake.reconstruction.compounding import finish_paste, finish_votes
        from rsv_drake.reconstruction.lattice import lattice_grid

        grid = lattice_grid(self.box_lo, self.box_hi, self.spacing, frame="N")
        ox, oy, oz = self.grid.shape_xyz
        i, j, k = (self.box_lo - self.lo).tolist()
        nx, ny, nz = grid.shape_xyz
        box = (slice(k, k + nz), slice(j, j + ny), slice(i, i + nx))

        def crop(a: np.ndarray) -> np.ndarray:
            return np.ascontiguousarray(a.reshape(oz, oy, ox)[box]).reshape(-1)

        counts = np.ascontiguousarray(self.counts.reshape(2, oz, oy, ox)[(slice(None), *box)])
        mask = finish_votes(
            counts.reshape(2, -1),
            crop(self.latest),
            _LABEL_IDS,
            grid,
            fill_radius_voxels,
            frames_used=self.frames,
            frames_skipped=0,
        )
        bmode = None
        if self.bmode:
            bmode = finish_paste(
                crop(self.out),
                crop(self.acc),
                grid,
                self.settings,
                frames_used=self.frames,
                frames_skipped=0,
                pixels_inserted=self.pixels_inserted,
                accumulation_overflows=self.overflows,
            )
        return bmode, mask


class IncrementalCompounder:
    """Compounds a scan's lobes online; :meth:`finish` equals the offline ``compound_lobes``.

    Args:
        image_to_probe_mm: 4x4 Image-to-Probe calibration (pixel (u, v, 0, 1) -> probe frame, mm).
        X_WN: 4x4 pose of the reconstruction frame N (the phantom) in the world (metres).
        spacing_mm: lattice spacing of N (mm).
        bmode: also compound the B-mode images (MEAN); False keeps no image.
        pixel_rejection: B-mode pixels darker than this are left out (uncoupled columns).
        keep_largest_component: keep only each lobe mask's largest connected body at the end.
        offset_s: temporal calibration: an image stamped t takes the pose at ``t + offset_s``.
        sides: the side of each lobe index (default right, then left), as ``lobe_sweeps``.
        memory_budget_bytes: refuse accumulators over this size (default 4 GB).

    Feed :meth:`add_pose` and :meth:`add_frame` as samples arrive, each stream in time order.
    """

    def __init__(
        self,
        *,
        image_to_probe_mm: np.ndarray,
        X_WN: np.ndarray,
        spacing_mm: float = 0.3,
        bmode: bool = True,
        pixel_rejection: float | None = 4.0,
        keep_largest_component: bool = True,
        offset_s: float = 0.0,
        sides: list[str] | None = None,
        memory_budget_bytes: float | None = None,
    ):
        calib = np.array(image_to_probe_mm, dtype=float)
        if calib.shape != (4, 4) or not np.all(np.isfinite(calib)):
            raise RsvError(f"image_to_probe_mm must be a finite 4x4 matrix, got {calib.shape}")
        X_WN = np.asarray(X_WN, dtype=float)
        if X_WN.shape != (4, 4):
            raise RsvError(f"X_WN must be a 4x4 matrix, got {X_WN.shape}")
        self._calib = calib
        self._X_NW = np.linalg.inv(X_WN)  # as lobe_sweeps computes it
        self._settings = lobe_settings(spacing_mm, pixel_rejection)
        self._settings.validate()
        self._bmode = bool(bmode)
        self._keep_largest = bool(keep_largest_component)
        self._offset_s = float(offset_s)
        self._names = dict(LOBE_SIDES) if sides is None else dict(enumerate(sides))
        self._memory_budget_bytes = memory_budget_bytes
        self._t = np.zeros(1024)
        self._X = np.zeros((1024, 4, 4))
        self._n_poses = 0
        self._pending: deque[_Frame] = deque()
        self._lobes: dict[int, _LobeAccumulator] = {}
        self._current_lobe: int | None = None
        self._last_frame_time = -math.inf
        self._version = 0  # bumped by every sample taken
        self._finished: tuple[int, list[int], ScanVolumes | None] = (-1, [], None)
        self._total: tuple[tuple, int] = ((), 0)
        self.duplicate_frames = 0  # frames not newer than the previous one (skipped)

    @property
    def frames_inserted(self) -> int:
        """Frames voted so far, all lobes."""
        # list(): a background worker may add a lobe while this runs in another thread
        return sum(acc.frames for acc in list(self._lobes.values()))

    @property
    def frames_pending(self) -> int:
        """Frames waiting for a pose sample at or after their image time."""
        return len(self._pending)

    @property
    def lobes(self) -> list[int]:
        """The lobe indices seen so far, in order."""
        return sorted(self._lobes)

    def compounded_frames(self, lobe: int) -> tuple[np.ndarray, np.ndarray]:
        """The image times (n,) and probe poses in N ((n, 4, 4), mm) of the frames compounded
        into a lobe so far, in order: ``LobeSweep.times`` and ``LobeSweep.X_NP_mm`` offline."""
        acc = self._lobes.get(int(lobe))
        if acc is None or not acc.frames:
            return np.zeros(0), np.zeros((0, 4, 4))
        return np.array(acc.times), np.stack(acc.poses)

    def add_pose(self, time_s: float, X_WP: np.ndarray) -> None:
        """Take one probe pose sample (robot time in s, X_WP 4x4 in metres).

        A sample at the time of the previous one is ignored (the offline path keeps the first of
        equal times); an earlier one is refused: the streams arrive in time order.
        """
        from rsv_drake.reconstruction.interpolation import check_rigid
        from rsv_drake.reconstruction.lattice import poses_in_frame_mm

        t = float(time_s)
        if not math.isfinite(t):
            raise RsvError("tracking timestamps contain NaN; repair or drop those samples")
        n = self._n_poses
        if n and t <= self._t[n - 1]:
            if t == self._t[n - 1]:
                return
            raise RsvError(
                f"probe pose at {t:.6f} s after one at {self._t[n - 1]:.6f} s: poses must "
                "arrive in time order"
            )
        X_NP = poses_in_frame_mm(self._X_NW, np.asarray(X_WP, dtype=float).reshape(1, 4, 4))
        check_rigid(X_NP)
        if n == self._t.shape[0]:
            self._t = np.concatenate([self._t, np.zeros(n)])
            self._X = np.concatenate([self._X, np.zeros((n, 4, 4))])
        self._t[n] = t
        self._X[n] = X_NP[0]
        self._n_poses = n + 1
        self._version += 1
        self._resolve()

    def add_frame(
        self, time_s: float, lobe: int, image: np.ndarray, mask: np.ndarray | None = None
    ) -> bool:
        """Take one recorded frame (image time in s, lobe index, uint8 HxW image, 0/1 mask or
        None); returns False for a time not newer than the previous frame's (skipped and counted
        in ``duplicate_frames``, as the sweep log's writer does). The arrays are copied."""
        t = float(time_s)
        if not t > self._last_frame_time:
            self.duplicate_frames += 1
            return False
        image = np.asarray(image)
        if image.ndim != 2:
            raise RsvError(f"frames must be HxW images, got shape {image.shape}")
        if self._bmode and image.dtype != np.uint8:
            raise RsvError(f"B-mode frames must be uint8, got {image.dtype}")
        if mask is not None:
            mask = np.asarray(mask)
            if mask.shape != image.shape:
                raise RsvError(f"mask shape {mask.shape} does not match image {image.shape}")
            mask = (mask != 0).astype(np.uint8)  # what the recording keeps (bits)
        lobe = int(lobe)
        self._last_frame_time = t
        self._pending.append(
            _Frame(t, lobe, image.shape, image.copy() if self._bmode else None, mask)
        )
        if lobe not in self._lobes:
            side = self._names.get(lobe, f"lobe{lobe}")
            self._lobes[lobe] = _LobeAccumulator(
                side, self._settings, self._bmode, self._memory_budget_bytes
            )
        self._current_lobe = lobe
        self._version += 1
        self._resolve()
        return True

    def _pose_at(self, q: float) -> np.ndarray:
        """The pose in N (mm) at q, interpolated as ``interpolate_poses`` does it offline: the
        samples around q are the offline ones, since every sample up to q has arrived."""
        from rsv_drake.reconstruction.interpolation import interpolate_pose

        n = self._n_poses
        if n == 1:
            return self._X[0].copy()
        seg = int(np.searchsorted(self._t[:n], q, side="right")) - 1
        seg = min(max(seg, 0), n - 2)
        t0, t1 = float(self._t[seg]), float(self._t[seg + 1])
        return interpolate_pose(t0, self._X[seg], t1, self._X[seg + 1], q)

    def _resolve(self) -> None:
        """Compound the waiting frames whose image time a pose sample has reached."""
        from rsv_drake.reconstruction.lattice import pixel_to_lattice

        n = self._n_poses
        while self._pending and n:
            frame = self._pending[0]
            q = frame.time + self._offset_s
            if q > self._t[n - 1]:
                break  # no pose at or after it yet; later frames are later still
            self._pending.popleft()
            acc = self._lobes[frame.lobe]
            if not q >= self._t[0]:
                acc.dropped["outside tracked range"] += 1
            elif frame.mask is None:
                acc.dropped["no mask"] += 1
            else:
                X_NP = self._pose_at(q)
                mats = pixel_to_lattice(X_NP[None], self._calib, self._settings.spacing_mm)
                acc.add(X_NP, mats, frame)

    def _voxel_ml(self) -> float:
        return float(np.prod(self._settings.spacing_mm)) / 1000.0

    def lobe_volume_ml(self, lobe: int | None = None) -> float:
        """Running volume of a lobe (default: the lobe of the latest frame), ml: the voxels that
        thyroid wins by majority of the votes so far (ties: the latest pixel), before hole
        filling; 0 before its first frame is compounded. Kept up to date by the votes
        themselves, so a query costs nothing."""
        lobe = self._current_lobe if lobe is None else int(lobe)
        acc = self._lobes.get(lobe)
        if acc is None:
            return 0.0
        return acc.thyroid_voxels * self._voxel_ml()

    def volume_ml(self) -> float:
        """Running volume of all lobes so far (their union on the lattice), ml.

        The lobes' running counts less the voxels a lobe shares with an earlier one, counted on
        the common part of their boxes only (cached per number of frames inserted)."""
        accs = [self._lobes[k] for k in sorted(self._lobes) if self._lobes[k].frames]
        key = tuple((id(a), a.frames) for a in accs)
        if key != self._total[0]:
            total = 0
            for i, acc in enumerate(accs):
                total += acc.thyroid_voxels - _shared_with_earlier(acc, accs[:i])
            self._total = (key, total)
        return self._total[1] * self._voxel_ml()

    def finish(self, lobes: list[int] | None = None) -> ScanVolumes:
        """The scan's volumes from everything taken so far, as ``compound_lobes`` computes them
        from the recording: frames still waiting for a later pose are left out and counted
        outside the tracked range. ``lobes``: only these lobe indices (default: every lobe
        seen). Leaves the compounding as it was (more samples may follow) and returns the same
        object until one does."""
        chosen = sorted(self._lobes) if lobes is None else sorted(set(lobes) & set(self._lobes))
        version, key, result = self._finished
        if version == self._version and key == chosen and result is not None:
            return result
        if self._n_poses < 2:
            raise RsvError("the recording holds fewer than two probe poses: nothing to compound")
        waiting: dict[int, int] = {}
        for frame in self._pending:
            waiting[frame.lobe] = waiting.get(frame.lobe, 0) + 1
        bmodes, masks, sides, frames, dropped, gaps, reaches = [], [], [], [], [], [], []
        for lobe in chosen:
            acc = self._lobes[lobe]
            require_lobe_frames(acc.side, acc.frames)
            gap, radius, reach = sweep_fill(
                np.array(acc.poses), self._calib, acc.shape_hw, self._settings.spacing_mm[0]
            )
            gaps.append(gap)
            reaches.append(reach)
            bmode, mask = acc.finish(radius)
            if bmode is not None:
                bmodes.append(bmode)
            masks.append(mask)
            sides.append(acc.side)
            frames.append(acc.frames)
            d = dict(acc.dropped)
            d["outside tracked range"] += waiting.get(lobe, 0)
            dropped.append(d)
        result = finish_scan(
            bmodes,
            masks,
            keep_largest_component=self._keep_largest,
            memory_budget_bytes=self._memory_budget_bytes,
            sides=sides,
            frames=frames,
            dropped_frames=dropped,
            largest_gap_mm=gaps,
            fill_reach_mm=reaches,
        )
        self._finished = (self._version, chosen, result)
        return result


def _shared_with_earlier(acc: _LobeAccumulator, earlier: list[_LobeAccumulator]) -> int:
    """Voxels thyroid wins in ``acc`` and in any of ``earlier`` (on the lattice)."""
    boxes = []
    for other in earlier:
        lo, hi = np.maximum(acc.box_lo, other.box_lo), np.minimum(acc.box_hi, other.box_hi)
        if np.all(hi >= lo):
            boxes.append((other, lo, hi))
    if not boxes:
        return 0
    lo = np.min([b[1] for b in boxes], axis=0)
    hi = np.max([b[2] for b in boxes], axis=0)
    claimed = np.zeros(tuple((hi - lo + 1)[::-1].tolist()), dtype=np.bool_)
    for other, blo, bhi in boxes:
        s, e = blo - lo, bhi - lo + 1
        claimed[s[2] : e[2], s[1] : e[1], s[0] : e[0]] |= other.thyroid_mask(blo, bhi)
    return int(np.count_nonzero(acc.thyroid_mask(lo, hi) & claimed))
