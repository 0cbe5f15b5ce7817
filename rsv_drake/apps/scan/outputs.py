"""A scan's files: ``write_scan(result, out)`` after :func:`~rsv_drake.apps.scan.run.run`.

``DIR/`` then holds ``report.json`` (:meth:`ScanResult.report`: the volume, ground truth, error,
per-lobe volumes, frames and volume left out, force statistics while recording, events, the
scenario actually run), ``report.md`` and the self-contained ``report.html`` with figures,
``sweeps/`` (PLUS ``.igs.mha`` B-mode and mask sweeps per lobe and a PLUS XML configuration with
the image source's Image-to-Probe calibration), ``volumes/`` (NRRD volumes for 3D Slicer) and
``recording/`` (the crash-safe raw recording the scenario's recorder wrote during the run).

A scan the safety supervisor ended writes a partial report instead and raises
:class:`ScanStopped`, one line naming the cause: ``stopped.json`` (the stop's time, cause and
frames at its top level, and the report's fields: force statistics, events, the volumes of the
lobes whose recording ended before the stop), ``report.md`` / ``report.html`` with the force,
path and corrections figures, those lobes' NRRD volumes, and the recording, which stays.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rsv_drake.apps.scan.run import ScanResult
from rsv_drake.errors import RsvError


class ScanStopped(RsvError):
    """The safety supervisor ended the scan; the message names the cause (one line).

    ``stopped_at_s``, ``cause`` and ``frames_recorded`` are the same facts as fields, and
    :meth:`summary` the line without the recording's place."""

    def __init__(
        self, *, stopped_at_s: float, cause: str, frames_recorded: int, recording: Path | None
    ) -> None:
        self.stopped_at_s = stopped_at_s
        self.cause = cause
        self.frames_recorded = frames_recorded
        where = f" are in {recording}" if recording is not None else " were not recorded"
        super().__init__(f"{self.summary()}{where}")

    def summary(self) -> str:
        """The line without where the recording lies."""
        return (
            f"scan stopped by the safety supervisor at t = {self.stopped_at_s:.3f} s "
            f"({self.cause}); {self.frames_recorded} frames recorded until then"
        )


def recording_dir(result: ScanResult) -> Path | None:
    """Where the scan's crash-safe recording lies (None: the scenario recorded nothing)."""
    rec = result.scenario.recorder
    return None if rec is None else Path(rec.directory)


def write_scan(
    result: ScanResult,
    out: str | Path,
    *,
    figures: bool = True,
    volumes: bool = True,
    sweeps: bool = True,
    extra: dict | None = None,
) -> dict:
    """Write the scan's files into ``out`` (see the module docstring); returns the report.

    Args:
        result: what :func:`~rsv_drake.apps.scan.run.run` returned.
        out: the output directory (made if missing).
        figures: the figures and ``report.md`` / ``report.html`` (they need the recording and
            the B-mode volumes).
        volumes: the NRRD volumes.
        sweeps: the PLUS sweep files (they need the recording's frames).
        extra: more keys for ``report.json`` (e.g. the Meshcat replay's path).

    Raises:
        ScanStopped: the safety supervisor ended the scan (``stopped.json`` is written first).
    """
    from rsv_drake.report.scan_report import write_json

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    report = result.report()
    report.update(extra or {})
    recording = recording_dir(result)
    if recording is not None:
        report["recording"] = str(_relative(recording, out))
    if result.stopped is not None:
        _write_partial(result, report, recording, out, figures=figures, volumes=volumes)
        raise ScanStopped(
            stopped_at_s=result.stopped.stopped_at_s,
            cause=result.stopped.cause,
            frames_recorded=result.stopped.frames_recorded,
            recording=recording,
        )
    log = None
    if (sweeps or figures) and recording is not None:
        from rsv_drake.recording.sweep_log import read_sweep_log

        log = read_sweep_log(recording)
    if sweeps and log is not None:
        _write_sweeps(result, log, out, report)
    if volumes:
        write_volumes(result.volumes, result.scenario.scan.lobes, out / "volumes")
        report["volumes"] = {"bmode": "volumes/", "thyroid_union": "volumes/thyroid_union.nrrd"}
    if figures:
        if log is None or not result.volumes.bmode:
            raise RsvError(
                "the scan report's figures need the recording and the B-mode volumes: keep the "
                "scenario's recorder and compounder.bmode, or write without figures"
            )
        report["report"] = str(_write_figures(result, log, report, out))
    write_json(report, out / "report.json")
    return report


def _write_partial(
    result: ScanResult, report: dict, recording: Path | None, out: Path, *, figures, volumes
) -> None:
    """A stopped scan's files: what it measured before the stop (see the module docstring).
    The figures and volumes are extras: ``stopped.json`` is written whatever becomes of them."""
    from rsv_drake.report.scan_report import write_json

    path = out / "stopped.json"
    write_json({**report, **report["stopped"]}, path)
    if volumes and result.volumes is not None:
        write_volumes(result.volumes, result.volumes.sides, out / "volumes")
        report["volumes"] = {"bmode": "volumes/", "thyroid_union": "volumes/thyroid_union.nrrd"}
    if figures and recording is not None:
        from rsv_drake.recording.sweep_log import read_sweep_log

        log = read_sweep_log(recording)
        report["report"] = str(_write_figures(result, log, report, out, partial=True))
    write_json({**report, **report["stopped"]}, path)


def _relative(path: Path, base: Path) -> Path:
    try:
        return path.resolve().relative_to(base.resolve())
    except ValueError:
        return path


def _write_sweeps(result: ScanResult, log, out: Path, report: dict) -> None:
    from rsv_drake.reconstruction.lobes import lobe_sweeps, write_lobe_sweep

    s = result.scenario
    calibration = s.ultrasound.geometry().image_to_probe_mm
    for sw, entry in zip(
        lobe_sweeps(log, s.X_WN().GetAsMatrix4(), sides=s.scan.lobes, images=True),
        report["lobes"],
        strict=True,
    ):
        paths = write_lobe_sweep(sw, calibration, out / "sweeps")
        entry["sweep_file"] = str(paths["bmode"].relative_to(out))
        entry["mask_sweep_file"] = str(paths["mask"].relative_to(out))
        entry["plus_config"] = str(paths["config"].relative_to(out))


def write_volumes(vols, sides, directory: Path) -> None:
    """The lobes' B-mode (when compounded) and mask volumes and their union, as NRRD."""
    from rsv_drake.reconstruction import write_volume

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    for side, bm in zip(sides, vols.bmode, strict=False):  # none without B-mode compounding
        write_volume(directory / f"{side}_bmode.nrrd", bm)
    for side, mk in zip(sides, vols.masks, strict=True):
        write_volume(directory / f"{side}_thyroid.nrrd", mk)
    write_volume(directory / "thyroid_union.nrrd", vols.union)


def _write_figures(
    result: ScanResult, log, report: dict, out: Path, *, partial: bool = False
) -> Path:
    """The figures, ``report.html`` and ``report.md`` (returned, relative to ``out``).
    ``partial`` (a stopped scan): force, path and corrections only, from whatever the
    recording holds."""
    from rsv_drake.report import scan_report as sr

    s = result.scenario
    figdir = out / "figures"
    figdir.mkdir(exist_ok=True)
    setpoint = s.controller.force_setpoint_n
    figs = {}
    if log.pose_times.size >= 2:  # a stop in the first moments may leave fewer
        figs["Contact force"] = sr.plot_force(log, setpoint, figdir / "force.png")
        figs["Probe path"] = sr.plot_probe_path(log, figdir / "path.png")
    figs["Corrections"] = sr.plot_corrections(log.events, figdir / "corrections.png")
    if not partial:
        figs["Frames at key events"] = sr.plot_key_frames(log, figdir / "frames.png")
        vols = result.volumes
        for side, bm, mk in zip(s.scan.lobes, vols.bmode, vols.masks, strict=False):
            img = np.transpose(bm.data, (2, 1, 0))  # [z, y, x] -> [x, y, z]
            mask = np.transpose(mk.data, (2, 1, 0))
            figs[f"Compounded {side} lobe"] = sr.plot_volume_slices(
                img, mask, bm.grid.spacing_mm, figdir / f"{side}_slices.png"
            )
    rel = {k: str(v.relative_to(out)) for k, v in figs.items()}
    sr.write_html(report, rel, out / "report.html")
    return sr.write_markdown(report, rel, out / "report.md").relative_to(out)
