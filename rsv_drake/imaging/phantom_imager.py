"""Frames of a phantom: its cached label volume, a probe, tissue acoustics and a seed together.

:class:`PhantomImager` is what the station's synthesizer and ``rsv image`` share: a
:class:`~rsv_drake.imaging.sampling.VolumeLabelSampler` over the phantom's label volume (built once
and cached on disk by :func:`rsv_drake.phantom.build_phantom`, read once per process and kept in
memory, since a 0.2 mm volume of cirs074 is 240 MB and takes about 2 s to read) and
:func:`rsv_drake.imaging.bmode.synthesize_frame`.

``frame_on_skin`` images a pose as if the skin followed the face without deforming anything but the
compression model: full coupling wherever the face is inside the neck, indentation from the
undeformed neck (:func:`rsv_drake.imaging.contact_coupling.column_indentation`). The station
instead takes coupling from the real contact surface.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rsv_drake.imaging.bmode import Frame, synthesize_frame
from rsv_drake.imaging.contact_coupling import column_indentation
from rsv_drake.imaging.probe import ProbeConfig
from rsv_drake.imaging.sampling import VolumeLabelSampler
from rsv_drake.imaging.tissue import TissueAcoustics
from rsv_drake.phantom.anatomy import Phantom

_SAMPLERS: dict[tuple[str, int], VolumeLabelSampler] = {}
_SAMPLERS_LOCK = threading.Lock()
_MAX_SAMPLERS = 2  # each holds a full label volume (cirs074 at 0.2 mm: 240 MB)


def phantom_label_sampler(
    phantom: Phantom, voxel_mm: float = 0.2, cache_dir: str | Path | None = None
) -> VolumeLabelSampler:
    """A label sampler over the phantom's cached label volume (built on first use).

    Kept in memory per (label volume file, modification time): stations built in one process share
    it (the sampler is read-only).
    """
    from rsv_drake.phantom.build import build_phantom

    result = build_phantom(phantom, voxel_mm=voxel_mm, cache_dir=cache_dir)
    path = result.label_volume_path
    key = (str(path), path.stat().st_mtime_ns)
    with _SAMPLERS_LOCK:
        hit = _SAMPLERS.get(key)
        if hit is not None:
            return hit
        vol = result.label_volume
        sampler = VolumeLabelSampler(vol.data, vol.origin_m, vol.spacing_m)
        if len(_SAMPLERS) >= _MAX_SAMPLERS:
            _SAMPLERS.pop(next(iter(_SAMPLERS)))
        _SAMPLERS[key] = sampler
        return sampler


@dataclass(frozen=True)
class PhantomImager:
    """Synthesize frames of one phantom with one probe, acoustics and seed."""

    phantom: Phantom
    sampler: VolumeLabelSampler
    config: ProbeConfig
    acoustics: TissueAcoustics
    seed: int = 0

    @staticmethod
    def make(
        phantom: Phantom,
        *,
        config: ProbeConfig | None = None,
        acoustics: TissueAcoustics | None = None,
        seed: int = 0,
        voxel_mm: float = 0.2,
        cache_dir: str | Path | None = None,
    ) -> PhantomImager:
        """An imager over the phantom's label volume at ``voxel_mm`` (built, cached on demand)."""
        return PhantomImager(
            phantom=phantom,
            sampler=phantom_label_sampler(phantom, voxel_mm, cache_dir),
            config=config if config is not None else ProbeConfig(),
            acoustics=acoustics
            if acoustics is not None
            else TissueAcoustics.with_overrides(phantom.definition.acoustics),
            seed=int(seed),
        )

    def frame(
        self,
        X_NP: np.ndarray,
        coupling: np.ndarray | None = None,
        indentation_m: np.ndarray | None = None,
        columns: np.ndarray | None = None,
        envelope: bool = True,
    ) -> Frame:
        """One frame at pose X_NP (4x4, m); coupling None means all elements coupled; columns
        (optional (cols,) bool) the image columns wanted and ``envelope`` whether to return the
        envelope (see ``synthesize_frame``)."""
        if coupling is None:
            coupling = np.ones(self.config.n_elements)
        return synthesize_frame(
            X_NP,
            self.sampler,
            coupling,
            indentation_m,
            self.config,
            self.acoustics,
            self.seed,
            columns=columns,
            envelope=envelope,
        )

    @property
    def surface_margin_m(self) -> float:
        """Half the label volume's voxel diagonal (m): see ``contact_coupling``'s docstring."""
        return 0.5 * float(np.linalg.norm(self.sampler.spacing))

    def indentation(self, X_NP: np.ndarray) -> np.ndarray:
        """Per-column face depth below the undeformed skin (m) less the voxel surface margin.

        :func:`~rsv_drake.imaging.contact_coupling.column_indentation` with
        ``surface_margin_m``; this is the indentation the synthesizer images with.
        """
        return column_indentation(
            X_NP, self.phantom.neck, self.config, surface_margin_m=self.surface_margin_m
        )

    def frame_on_skin(self, X_NP: np.ndarray) -> Frame:
        """A frame with full coupling and the indentation against the undeformed neck."""
        return self.frame(X_NP, None, self.indentation(X_NP))
