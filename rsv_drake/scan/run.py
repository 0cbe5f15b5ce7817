"""``run_scan``: a whole robotic scan of both lobes, from placement to volume and report.

Steps: load the scenario and the phantom; draw (or take) the operator's initial placement of each
lobe; build the scan diagram; simulate until the guidance reports done (progress on stderr); read
the crash-safe recording back; split it into lobe sweeps with interpolated poses; write them as
PLUS sweeps; compound images and masks; unite the lobes; count the volume; optionally compute the
radioiodine activity; write ``report.json``, ``report.md`` and figures.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.primitives import LogVectorOutput

from rsv_drake.errors import RsvError
from rsv_drake.guidance.placement import OperatorModel, nominal_placement
from rsv_drake.guidance.scan_logic import GuidanceParams, Mode
from rsv_drake.imaging.probe import probe_config_from_overrides
from rsv_drake.recording.sweep_log import SweepLogWriter, read_sweep_log
from rsv_drake.scan.diagram import build_scan_diagram
from rsv_drake.scan.postprocess import compound_lobes, lobe_sweeps, write_lobe_sweep

SIDES = ("right", "left")


@dataclass
class DoseParams:
    dose_gy: float
    uptake_percent: float
    teff_days: float


@dataclass
class ScanOptions:
    """What ``rsv scan`` takes (see its --help)."""

    out_dir: Path
    scenario_file: str | None = None
    scenario_name: str | None = None
    phantom: str | None = None  # overrides the scenario's phantom
    segmenter: str = "quicknat"
    corrections: str = "both"
    seed: int = 0
    randomize_placement: bool = True
    operator: OperatorModel = field(default_factory=OperatorModel)
    guidance: GuidanceParams = field(default_factory=GuidanceParams)
    spacing_mm: float = 0.3
    max_sim_time_s: float = 240.0
    dose: DoseParams | None = None
    meshcat: bool = False
    progress: bool = True
    write_figures: bool = True
    write_volumes: bool = True


def _progress(enabled: bool, text: str) -> None:
    if enabled:
        print(f"\r{text}", end="", file=sys.stderr, flush=True)


def initial_placements(phantom, X_WN: RigidTransform, options: ScanOptions) -> list:
    """The operator's initial probe pose X_WP per lobe (right first), seeded by ``options.seed``."""
    rng = np.random.default_rng(options.seed)
    out = []
    for side in SIDES:
        centre = phantom.lobe_centre_N(side)
        if options.randomize_placement:
            X_NP = options.operator.sample(phantom.neck, centre, rng)
        else:
            X_NP = nominal_placement(phantom.neck, centre[0], centre[1])
        out.append(X_WN @ X_NP)
    return out


def _force_stats(force: np.ndarray, setpoint: float) -> dict:
    if force.size == 0:
        return {"setpoint": setpoint, "mean": None, "rms_error": None, "max": None, "samples": 0}
    return {
        "setpoint": setpoint,
        "mean": float(force.mean()),
        "rms_error": float(np.sqrt(np.mean((force - setpoint) ** 2))),
        "max": float(force.max()),
        "samples": int(force.size),
    }


def run_scan(options: ScanOptions) -> dict:
    """Run one scan and write its outputs; returns the ``report.json`` content."""
    from rsv_drake.phantom import load_phantom
    from rsv_drake.scenario import load_scenario

    wall0 = time.monotonic()
    out = Path(options.out_dir)
    if (out / "report.json").exists():
        raise RsvError(f"{out} already holds a scan report: choose a new --out directory")
    out.mkdir(parents=True, exist_ok=True)
    scenario = load_scenario(filename=options.scenario_file, scenario_name=options.scenario_name)
    if options.phantom:
        scenario.phantom = options.phantom
    scenario.random_seed = options.seed
    phantom = load_phantom(scenario.phantom)
    if scenario.ultrasound is None:  # a scan needs images: the simulated scanner by default
        from rsv_drake.scenario import SimUltrasound

        scenario.ultrasound = SimUltrasound()
    probe = probe_config_from_overrides(scenario.ultrasound.probe)
    X_WN = scenario.neck.X_WN.GetDeterministicValue()
    placements = initial_placements(phantom, X_WN, options)
    options.guidance.corrections = options.corrections

    meshcat = None
    if options.meshcat:
        from pydrake.geometry import StartMeshcat

        meshcat = StartMeshcat()
    writer = SweepLogWriter(out / "recording")
    sd = build_scan_diagram(
        scenario,
        placements_W=placements,
        guidance=options.guidance,
        probe=probe,
        writer=writer,
        segmenter=options.segmenter,
        meshcat=meshcat,
    )
    from pydrake.systems.framework import DiagramBuilder

    builder = DiagramBuilder()
    scan = builder.AddNamedSystem("scan", sd.diagram)
    period = scenario.controller.control_period_s
    force_name = "contact.force_true" if scan.HasOutputPort("contact.force_true") else None
    force_log = LogVectorOutput(
        scan.GetOutputPort(force_name or "probe.contact_force"), builder, period
    )
    est_log = LogVectorOutput(scan.GetOutputPort("probe.contact_force"), builder, period)
    rec_log = LogVectorOutput(scan.GetOutputPort("recording"), builder, period)
    root = builder.Build()
    simulator = Simulator(root)
    ctx = simulator.get_mutable_context()
    from rsv_drake.application import initialize_placement

    initialize_placement(sd.contact, ctx)
    simulator.Initialize()
    g_ctx = sd.guidance.GetMyContextFromRoot(ctx)
    t = 0.0
    try:
        while t < options.max_sim_time_s:
            t = min(options.max_sim_time_s, t + 0.5)
            simulator.AdvanceTo(t)
            state = sd.guidance.GetOutputPort("state").Eval(g_ctx)
            _progress(
                options.progress,
                f"scan: t = {t:6.1f} s  lobe {SIDES[state.lobe]:5s}  {state.mode.value:15s} "
                f"frames {writer.frames_written}",
            )
            if state.mode is Mode.DONE:
                break
    finally:
        writer.close()
        _progress(options.progress, "\n")
    state = sd.guidance.GetOutputPort("state").Eval(g_ctx)
    sim_time = ctx.get_time()

    log = read_sweep_log(out / "recording")
    sweeps = lobe_sweeps(log, X_WN.GetAsMatrix4())
    lobes_report = []
    for sw in sweeps:
        paths = write_lobe_sweep(sw, probe, out / "sweeps")
        lobes_report.append(
            {
                "side": sw.side,
                "frames": int(len(sw.times)),
                "sweep_file": str(paths["bmode"].relative_to(out)),
                "mask_sweep_file": str(paths["mask"].relative_to(out)),
                "dropped_frames": sw.dropped,
            }
        )
    vols = compound_lobes(sweeps, probe, spacing_mm=options.spacing_mm)
    for entry, ml in zip(lobes_report, vols.lobe_ml, strict=True):
        entry["volume_ml"] = ml
    truth = phantom.ground_truth()
    volume = vols.volume_ml
    recording = rec_log.FindLog(ctx).data()[0] > 0.5
    force = force_log.FindLog(ctx).data()[0]
    est = est_log.FindLog(ctx).data()[0]
    activity = None
    if options.dose is not None:
        from rsv_drake.reconstruction import marinelli_activity_mbq

        activity, _ = marinelli_activity_mbq(
            volume, options.dose.dose_gy, options.dose.uptake_percent, options.dose.teff_days
        )
    report = {
        "volume_ml": volume,
        "ground_truth_ml": truth["thyroid_ml"],
        "error_percent": 100.0 * (volume / truth["thyroid_ml"] - 1.0),
        "lobes": lobes_report,
        "ground_truth_lobes_ml": truth["lobes_ml"],
        "force_n": _force_stats(force[recording], scenario.controller.force_setpoint_n),
        "force_n_estimated": _force_stats(est[recording], scenario.controller.force_setpoint_n),
        "force_n_max_whole_scan": float(force.max()) if force.size else None,
        "force_source": "simulated contact (ground truth)" if force_name else "joint torques",
        "corrections": options.corrections,
        "segmenter": options.segmenter,
        "seed": options.seed,
        "phantom": scenario.phantom,
        "activity_mbq": activity,
        "ends_found": list(state.ends_found),
        "completed": state.mode is Mode.DONE,
        "events": [
            {"t": e.time, "kind": e.kind, "lobe": e.lobe, "detail": e.detail} for e in state.events
        ],
        "placements_W": [X.GetAsMatrix4().tolist() for X in placements],
        "sim_time_s": sim_time,
        "wall_time_s": time.monotonic() - wall0,
    }
    report["real_time_factor"] = sim_time / max(report["wall_time_s"], 1e-9)
    from rsv_drake.report.scan_report import write_json

    if options.write_volumes:
        _write_volumes(vols, out / "volumes")
        report["volumes"] = {"bmode": "volumes/", "thyroid_union": "volumes/thyroid_union.nrrd"}
    if options.write_figures:
        report["report"] = str(_write_figures(log, vols, report, scenario, out))
    write_json(report, out / "report.json")
    return report


def _write_volumes(vols, directory: Path) -> None:
    from rsv_drake.reconstruction import write_volume

    directory.mkdir(parents=True, exist_ok=True)
    for side, bm, mk in zip(SIDES, vols.bmode, vols.masks, strict=False):
        write_volume(directory / f"{side}_bmode.nrrd", bm)
        write_volume(directory / f"{side}_thyroid.nrrd", mk)
    write_volume(directory / "thyroid_union.nrrd", vols.union)


def _write_figures(log, vols, report, scenario, out: Path) -> Path:
    from rsv_drake.report import scan_report as sr

    figdir = out / "figures"
    figdir.mkdir(exist_ok=True)
    figs = {
        "Contact force": sr.plot_force(
            log, scenario.controller.force_setpoint_n, figdir / "force.png"
        ),
        "Probe path": sr.plot_probe_path(log, figdir / "path.png"),
        "Corrections": sr.plot_corrections(log.events, figdir / "corrections.png"),
        "Frames at key events": sr.plot_key_frames(log, figdir / "frames.png"),
    }
    for side, bm, mk in zip(SIDES, vols.bmode, vols.masks, strict=False):
        img = np.transpose(bm.data, (2, 1, 0))  # [z, y, x] -> [x, y, z]
        mask = np.transpose(mk.data, (2, 1, 0))
        figs[f"Compounded {side} lobe"] = sr.plot_volume_slices(
            img, mask, bm.grid.spacing_mm, figdir / f"{side}_slices.png"
        )
    rel = {k: str(v.relative_to(out)) for k, v in figs.items()}
    return sr.write_markdown(report, rel, out / "report.md").relative_to(out)
