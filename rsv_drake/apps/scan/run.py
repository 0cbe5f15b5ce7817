"""``run_scan``: a whole robotic scan of both lobes, from placement to volume and report.

Steps: load the scenario and the phantom; draw (or take) the operator's initial placement of each
lobe; build the scan diagram; simulate until the guidance reports done (progress on stderr); read
the crash-safe recording back; split it into lobe sweeps with interpolated poses; write them as
PLUS sweeps; compound images and masks; unite the lobes; count the volume; optionally compute the
radioiodine activity; write ``report.json``, ``report.md`` and figures.

The same diagram runs on the simulation station or, with ``hardware=True``, on the ``!LcmIiwa``
station (a real iiwa behind drake-iiwa-driver, or ``rsv robot-sim``), frames from LCM by default.
What differs is only what cannot exist on hardware: the oracle segmenter (it reads the simulated
ground truth) is refused; the force in the report is the estimate from the measured joint torques;
the arm is not placed (it is where the operator left it: start ``rsv robot-sim`` with the scan's
``--seed``, ``--phantom`` and ``--lobes`` and it starts at the scan's first placement); the loop
runs paced at real time (:class:`~rsv_drake.hardware.pacing.SlippingPacer`) after waiting up to
``status_timeout_s`` for the first robot status.

The safety supervisor is in the loop by default (both backends). When it ends the scan (RETRACT or
STOP: a force, workspace or joint limit, the robot's status lost, an external stop) the arm gets
``stop_grace_s`` to retract, the recording is closed (it loads with
:func:`~rsv_drake.recording.sweep_log.read_sweep_log`), ``stopped.json`` holds the events and the
stale-status trip latencies, and :class:`ScanStopped` names the cause in one line.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.primitives import LogVectorOutput

from rsv_drake.apps.scan.diagram import ORACLE_ON_HARDWARE, build_scan_diagram
from rsv_drake.errors import RsvError
from rsv_drake.guidance.placement import OperatorModel, nominal_placement
from rsv_drake.guidance.scan_logic import GuidanceParams, Mode
from rsv_drake.hardware.lcm_bus import DEFAULT_IMAGE_LCM_URL, DEFAULT_LCM_URL
from rsv_drake.imaging.probe import probe_config_from_overrides
from rsv_drake.machine import code_version, machine_info
from rsv_drake.reconstruction.lobes import compound_lobes, lobe_sweeps, write_lobe_sweep
from rsv_drake.recording.sweep_log import SweepLogWriter, read_sweep_log
from rsv_drake.robot.safety_rules import Action

SIDES = ("right", "left")


class ScanStopped(RsvError):
    """The safety supervisor ended the scan; the message names the cause (one line).

    ``stopped_at_s``, ``cause`` and ``frames_recorded`` are the same facts as fields, and
    :meth:`summary` the line without the recording's place, for a caller whose recording is
    scratch (a study job deletes it)."""

    def __init__(
        self, *, stopped_at_s: float, cause: str, frames_recorded: int, recording: Path
    ) -> None:
        self.stopped_at_s = stopped_at_s
        self.cause = cause
        self.frames_recorded = frames_recorded
        super().__init__(f"{self.summary()} are in {recording}")

    def summary(self) -> str:
        """The line without where the recording lies."""
        return (
            f"scan stopped by the safety supervisor at t = {self.stopped_at_s:.3f} s "
            f"({self.cause}); {self.frames_recorded} frames recorded until then"
        )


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
    meshcat_html: Path | None = None  # write a self-contained Meshcat replay of the scan here
    progress: bool = True
    write_figures: bool = True
    write_volumes: bool = True
    # the PLUS sweep files and the compounded B-mode volumes; False (the studies, which need the
    # volume only) skips them and compounds the masks alone: about 5 s less a lobe
    bmode_outputs: bool = True
    # "all" image columns, or only those the scan "consumed": with the oracle segmenter and no
    # B-mode outputs only the shadow detector reads the image, at its margin strips (none without
    # shadow prevention, and then no contact coupling either: us.coupling reads NaN); the rest of
    # each frame is left black and its cost saved (the studies)
    image_columns: str = "all"
    # fsync period of the crash-safe recording (s; every record is flushed to the OS at once, so
    # only an OS crash or power loss can lose more); the studies' scratch recordings use inf
    recording_sync_period_s: float = 0.5
    # keep each lobe mask's largest connected body (a lobe is one organ; bodies apart from it are
    # structures mistaken for thyroid); the volume dropped is reported per lobe
    keep_largest_component: bool = True
    lobes: tuple[str, ...] = SIDES  # the lobes to scan, in scan order
    safety: bool = True  # the safety supervisor and override in the loop
    weights: str | None = None  # QuickNAT weights file (default: the shipped weights)
    # torch threads of the QuickNAT; one leaves a core to the control loop (on 2 busy cores, 2
    # threads took 440 ms a frame, 1 thread 33 ms)
    segmenter_threads: int | None = 1
    hardware: bool = False  # the !LcmIiwa station: a robot (or rsv robot-sim) on lcm_url
    lcm_url: str = DEFAULT_LCM_URL
    image_lcm_url: str = DEFAULT_IMAGE_LCM_URL
    status_timeout_s: float = 10.0  # wait for the first robot status (s, wall clock)
    realtime_rate: float = 1.0  # hardware pacing (1.0 on a robot)
    stop_grace_s: float = 1.0  # after a safety stop: time for the retract before closing (s)


def _progress(enabled: bool, text: str) -> None:
    if enabled:
        print(f"\r{text}", end="", file=sys.stderr, flush=True)


def check_image_columns(options: ScanOptions) -> None:
    """RsvError unless ``options.image_columns`` is "all", or "consumed" on a scan whose image
    only the guidance reads (simulated, oracle segmenter, no B-mode outputs)."""
    if options.image_columns not in ("all", "consumed"):
        raise RsvError(f"image_columns must be 'all' or 'consumed', got {options.image_columns!r}")
    if options.image_columns == "consumed" and (
        options.segmenter != "oracle" or options.bmode_outputs or options.hardware
    ):
        raise RsvError(
            "image_columns='consumed' leaves out image columns that QuickNAT, the B-mode "
            "outputs and a real scanner need: use it only on a simulated oracle scan with "
            "bmode_outputs off, or use image_columns='all'"
        )


def consumed_image_columns(n_cols: int, guidance: GuidanceParams) -> np.ndarray:
    """(n_cols,) bool: the image columns an oracle-segmented scan reads, the shadow detector's
    margin strips with shadow prevention on, none without."""
    from rsv_drake.guidance.detectors import shadow_margin_columns

    if not guidance.uses("shadow"):
        return np.zeros(n_cols, dtype=bool)
    return shadow_margin_columns(n_cols, guidance.shadow_margin_fraction)


def check_lobes(lobes) -> tuple[str, ...]:
    """``lobes`` as a tuple of distinct sides, or RsvError."""
    lobes = tuple(lobes)
    if not lobes or len(set(lobes)) != len(lobes) or not set(lobes) <= set(SIDES):
        raise RsvError(f"lobes must be distinct sides among {', '.join(SIDES)}, got {lobes}")
    return lobes


def initial_placements(phantom, X_WN: RigidTransform, options: ScanOptions) -> list:
    """The operator's initial probe pose X_WP per scanned lobe (``options.lobes`` order), seeded
    by ``options.seed``; each lobe's pose is the same whichever lobes are scanned."""
    rng = np.random.default_rng(options.seed)
    by_side = {}
    for side in SIDES:  # always draw both, in a fixed order
        centre = phantom.lobe_centre_N(side)
        if options.randomize_placement:
            X_NP = options.operator.sample(phantom.neck, centre, rng)
        else:
            X_NP = nominal_placement(phantom.neck, centre[0], centre[1])
        by_side[side] = X_WN @ X_NP
    return [by_side[side] for side in check_lobes(options.lobes)]


def start_placement(
    scenario,
    *,
    seed: int,
    randomize_placement: bool = True,
    lobes: tuple[str, ...] = SIDES,
    phantom: str | None = None,
) -> RigidTransform:
    """Where ``rsv scan`` with these options starts: X_WP of its first lobe's placement.

    ``rsv robot-sim --seed`` starts its arm here, as an operator would have placed the probe.
    """
    from rsv_drake.phantom import load_phantom

    options = ScanOptions(
        out_dir=Path("."), seed=seed, randomize_placement=randomize_placement, lobes=lobes
    )
    X_WN = scenario.neck.X_WN.GetDeterministicValue()
    return initial_placements(load_phantom(phantom or scenario.phantom), X_WN, options)[0]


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


def _scan_scenario(options: ScanOptions):
    """The scenario of the run: file, phantom and seed; the LCM station with ``hardware``."""
    from rsv_drake.scenario import LcmIiwa, SimUltrasound, load_scenario

    scenario = load_scenario(filename=options.scenario_file, scenario_name=options.scenario_name)
    if options.phantom:
        scenario.phantom = options.phantom
    scenario.random_seed = options.seed
    if scenario.ultrasound is None:  # a scan needs images: the simulated scanner by default
        scenario.ultrasound = SimUltrasound()  # on hardware: the probe geometry of the images
    if options.hardware:
        from rsv_drake.apps.hardware_contact import hardware_scenario_of
        from rsv_drake.hardware.lcm_bus import check_lcm_url

        check_lcm_url(options.lcm_url)
        check_lcm_url(options.image_lcm_url)
        if not options.status_timeout_s > 0:
            raise RsvError("--status-timeout must be > 0 s")
        if not options.realtime_rate > 0:
            raise RsvError("--realtime-rate must be > 0")
        scenario = hardware_scenario_of(scenario, lcm_url=options.lcm_url)
        scenario.robot.image_lcm_url = options.image_lcm_url
        scenario.robot.status_timeout_s = options.status_timeout_s
    return scenario, isinstance(scenario.robot, LcmIiwa)


@dataclass
class ScanSetup:
    """What a scan is built from: its scenario, phantom, probe and the operator's placements."""

    scenario: Any
    hardware: bool  # the !LcmIiwa station
    phantom: Any
    probe: Any  # the synthesizer's (or the frame source's) ProbeConfig
    X_WN: RigidTransform
    placements_W: list  # initial X_WP per scanned lobe, in scan order


def prepare_scan(options: ScanOptions) -> ScanSetup:
    """The scenario of ``options`` (file, phantom, seed, backend) and the placements it gives."""
    from rsv_drake.phantom import load_phantom

    scenario, hardware = _scan_scenario(options)
    phantom = load_phantom(scenario.phantom)
    X_WN = scenario.neck.X_WN.GetDeterministicValue()
    return ScanSetup(
        scenario=scenario,
        hardware=hardware,
        phantom=phantom,
        probe=probe_config_from_overrides(scenario.ultrasound.probe),
        X_WN=X_WN,
        placements_W=initial_placements(phantom, X_WN, options),
    )


def _safety_summary(sd, ctx) -> dict:
    """The supervisor's events and, when the robot went silent, the stale-status trip latencies."""
    from rsv_drake.apps.hardware_contact import stale_status_latencies

    if sd.contact.safety is None:
        return {"enabled": False, "events": []}
    sup = sd.contact.safety.supervisor
    sup_ctx = sup.GetMyContextFromRoot(ctx)
    events = sup.events(sup_ctx)
    out = {
        "enabled": True,
        "events": [
            {"t": e.time, "kind": e.kind, "detail": e.detail, "action": e.action} for e in events
        ],
    }
    stale = stale_status_latencies(events, sup.last_status_arrival(sup_ctx), sd.safety_limits)
    if stale is not None:
        out["stale_status"] = stale
    return out


def run_scan(options: ScanOptions) -> dict:
    """Run one scan and write its outputs; returns the ``report.json`` content.

    Raises:
        ScanStopped: the safety supervisor ended the scan (the recording is kept).
        RsvError: bad options, a missing robot (hardware), no lobe found.
    """
    from rsv_drake.application import initialize_placement
    from rsv_drake.apps.hardware_contact import start_hardware_simulator

    wall0 = time.monotonic()
    out = Path(options.out_dir)
    lobes = check_lobes(options.lobes)
    if (out / "report.json").exists():
        raise RsvError(f"{out} already holds a scan report: choose a new --out directory")
    setup = prepare_scan(options)
    scenario, hardware, phantom = setup.scenario, setup.hardware, setup.phantom
    probe, X_WN, placements = setup.probe, setup.X_WN, setup.placements_W
    if hardware and options.segmenter == "oracle":
        raise RsvError(ORACLE_ON_HARDWARE)
    check_image_columns(options)
    if hardware and options.meshcat_html is not None:
        raise RsvError(
            "--meshcat-html replays the simulated station; the hardware station draws nothing"
        )
    options.guidance.corrections = options.corrections
    network = None
    if options.segmenter == "quicknat":  # load (and check) the weights before any output
        from rsv_drake.segmentation.inference import ThyroidSegmenter

        network = ThyroidSegmenter(options.weights, threads=options.segmenter_threads)

    meshcat = None
    if options.meshcat:
        from pydrake.geometry import StartMeshcat

        meshcat = StartMeshcat()
    elif options.meshcat_html is not None:
        from pydrake.geometry import Meshcat

        meshcat = Meshcat()  # localhost only; nobody watches, only the replay page is wanted
    out.mkdir(parents=True, exist_ok=True)
    writer = SweepLogWriter(out / "recording", sync_period_s=options.recording_sync_period_s)
    try:
        sd = build_scan_diagram(
            scenario,
            placements_W=placements,
            guidance=options.guidance,
            probe=probe,
            writer=writer,
            segmenter=options.segmenter,
            network=network,
            meshcat=meshcat,
            safety=options.safety,
        )
    except BaseException:
        writer.close()
        raise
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
    if options.image_columns == "consumed":
        synth = sd.contact.station.GetSubsystemByName("ultrasound")
        synth.set_image_columns(
            synth.GetMyMutableContextFromRoot(ctx),
            consumed_image_columns(probe.n_cols, options.guidance),
        )
    initialize_placement(sd.contact, ctx)  # hardware: nothing to do, the arm is where it is
    if options.meshcat_html is not None:
        from rsv_drake.apps.scan.replay import start_replay

        start_replay(meshcat, live=options.meshcat)
    pacer = None
    if hardware:  # real time, after the robot's first status
        simulator.set_target_realtime_rate(options.realtime_rate)
        try:
            pacer = start_hardware_simulator(simulator, scenario)
        except BaseException:
            writer.close()
            if writer.frames_written == 0:  # nothing happened: leave no half-made recording
                import shutil

                shutil.rmtree(out / "recording", ignore_errors=True)
            raise
        advance, chunk = pacer.advance_to, 0.1
    else:
        simulator.Initialize()
        advance, chunk = simulator.AdvanceTo, 0.5
    g_ctx = sd.guidance.GetMyContextFromRoot(ctx)
    scan_ctx = sd.diagram.GetMyContextFromRoot(ctx)
    has_safety = sd.diagram.HasOutputPort("safety.action")
    t = 0.0
    t_abort = None
    try:
        while t < options.max_sim_time_s:
            t = min(options.max_sim_time_s, ctx.get_time() + chunk)
            advance(t)
            state = sd.guidance.GetOutputPort("state").Eval(g_ctx)
            action = ""
            if has_safety:
                a = int(sd.diagram.GetOutputPort("safety.action").Eval(scan_ctx)[0])
                action = f"  safety {Action(a).name}"
            _progress(
                options.progress,
                f"scan: t = {t:6.1f} s  lobe {lobes[state.lobe]:5s}  {state.mode.value:15s} "
                f"frames {writer.frames_written}{action}",
            )
            if state.mode is Mode.DONE:
                break
            if state.mode is Mode.ABORTED:  # give the override time to retract, then close
                t_abort = t if t_abort is None else t_abort
                if t >= t_abort + options.stop_grace_s:
                    break
    finally:
        writer.close()
        _progress(options.progress, "\n")
    state = sd.guidance.GetOutputPort("state").Eval(g_ctx)
    sim_time = ctx.get_time()
    safety = _safety_summary(sd, ctx)
    guidance_events = [
        {"t": e.time, "kind": e.kind, "lobe": e.lobe, "detail": e.detail} for e in state.events
    ]
    safety_events = [{**e, "lobe": -1} for e in safety["events"]]
    events = sorted(guidance_events + safety_events, key=lambda e: e["t"])
    link = _link_summary(sd, ctx, pacer, options) if hardware else None
    if state.mode is Mode.ABORTED:
        if options.meshcat_html is not None:
            from rsv_drake.apps.scan.replay import finish_replay

            finish_replay(meshcat, options.meshcat_html, neck_W=X_WN.translation())
        raise _stopped(out, state, safety, events, link, writer, sim_time)

    log = read_sweep_log(out / "recording")
    if options.meshcat_html is not None:
        from rsv_drake.apps.scan.replay import finish_replay

        paths_W = [
            log.X_WP[(log.pose_lobes == i) & log.pose_recording, :3, 3] for i in range(len(lobes))
        ]
        finish_replay(
            meshcat, options.meshcat_html, probe_paths_W=paths_W, neck_W=X_WN.translation()
        )
    sweeps = lobe_sweeps(log, X_WN.GetAsMatrix4(), sides=lobes, images=options.bmode_outputs)
    lobes_report = []
    for sw in sweeps:
        entry = {"side": sw.side, "frames": int(len(sw.times)), "sweep_file": None}
        if options.bmode_outputs:
            paths = write_lobe_sweep(sw, probe, out / "sweeps")
            entry["sweep_file"] = str(paths["bmode"].relative_to(out))
            entry["mask_sweep_file"] = str(paths["mask"].relative_to(out))
        entry["dropped_frames"] = sw.dropped
        lobes_report.append(entry)
    vols = compound_lobes(
        sweeps,
        probe,
        spacing_mm=options.spacing_mm,
        bmode=options.bmode_outputs,
        keep_largest_component=options.keep_largest_component,
    )
    for entry, ml, dropped in zip(lobes_report, vols.lobe_ml, vols.dropped_ml, strict=True):
        entry["volume_ml"] = ml
        entry["dropped_ml"] = dropped
    truth = phantom.ground_truth()
    truth_ml = (
        truth["thyroid_ml"]
        if set(lobes) == set(SIDES)
        else float(sum(truth["lobes_ml"][side] for side in lobes))
    )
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
        "ground_truth_ml": truth_ml,
        "ground_truth_of": "thyroid" if set(lobes) == set(SIDES) else f"{'+'.join(lobes)} lobe",
        "error_percent": 100.0 * (volume / truth_ml - 1.0),
        "lobes": lobes_report,
        "ground_truth_lobes_ml": truth["lobes_ml"],
        "force_n": _force_stats(force[recording], scenario.controller.force_setpoint_n),
        "force_n_estimated": _force_stats(est[recording], scenario.controller.force_setpoint_n),
        "force_n_max_whole_scan": float(force.max()) if force.size else None,
        "force_source": "simulated contact (ground truth)"
        if force_name
        else "estimated from the measured joint torques (hardware has no ground truth)",
        "backend": f"hardware ({scenario.robot.lcm_url})" if hardware else "simulation",
        "corrections": options.corrections,
        # every guidance parameter the scan ran with (the paper's defaults plus ours)
        "guidance": dataclasses.asdict(options.guidance),
        "segmenter": options.segmenter,
        "seed": options.seed,
        "phantom": scenario.phantom,
        "activity_mbq": activity,
        "ends_found": list(state.ends_found),
        "completed": state.mode is Mode.DONE,
        "events": events,
        "safety": safety,
        "placements_W": [X.GetAsMatrix4().tolist() for X in placements],
        "sim_time_s": sim_time,
        "wall_time_s": time.monotonic() - wall0,
        "machine": machine_info(),
        "code": code_version(),
    }
    if link is not None:
        report["link"] = link
    if options.meshcat_html is not None:
        report["meshcat_html"] = str(options.meshcat_html)
    report["real_time_factor"] = sim_time / max(report["wall_time_s"], 1e-9)
    from rsv_drake.report.scan_report import write_json

    if options.write_volumes:
        _write_volumes(vols, lobes, out / "volumes")
        report["volumes"] = {"bmode": "volumes/", "thyroid_union": "volumes/thyroid_union.nrrd"}
    if options.write_figures:
        if not options.bmode_outputs:
            raise RsvError("the scan report's figures need the B-mode volumes: keep bmode_outputs")
        report["report"] = str(_write_figures(log, vols, lobes, report, scenario, out))
    write_json(report, out / "report.json")
    return report


def _link_summary(sd, ctx, pacer, options: ScanOptions) -> dict:
    """Hardware: the LCM URL, the pacing's stalls and the image link's counters."""
    station = sd.contact.station
    st_ctx = station.GetMyContextFromRoot(ctx)
    link = {
        "lcm_url": options.lcm_url,
        "image_lcm_url": options.image_lcm_url,
        "realtime_rate": options.realtime_rate,
        "stalls": pacer.slips,
        "slipped_s": pacer.slipped_s,
    }
    for name in ("us.frames_received", "us.dropped_frames"):
        if station.HasOutputPort(name):
            link[name.split(".")[1]] = int(station.GetOutputPort(name).Eval(st_ctx)[0])
    return link


def _stopped(out: Path, state, safety: dict, events, link, writer, sim_time) -> ScanStopped:
    """Write ``stopped.json`` and return the one-line error naming the cause."""
    from rsv_drake.report.scan_report import write_json

    trips = [e for e in safety["events"] if e["action"] >= Action.RETRACT]
    cause = f"{trips[0]['kind']}: {trips[0]['detail']}" if trips else "safety"
    t_stop = trips[0]["t"] if trips else sim_time
    write_json(
        {
            "completed": False,
            "stopped_at_s": t_stop,
            "cause": cause,
            "mode_at_stop": next(
                (e["detail"] for e in reversed(events) if e["kind"] == "aborted"), None
            ),
            "ends_found": list(state.ends_found),
            "frames_recorded": writer.frames_written,
            "recording": "recording/",
            "events": events,
            "safety": safety,
            "link": link,
            "sim_time_s": sim_time,
        },
        out / "stopped.json",
    )
    return ScanStopped(
        stopped_at_s=t_stop,
        cause=cause,
        frames_recorded=writer.frames_written,
        recording=out / "recording",
    )


def _write_volumes(vols, sides, directory: Path) -> None:
    from rsv_drake.reconstruction import write_volume

    directory.mkdir(parents=True, exist_ok=True)
    for side, bm in zip(sides, vols.bmode, strict=False):  # none without bmode_outputs
        write_volume(directory / f"{side}_bmode.nrrd", bm)
    for side, mk in zip(sides, vols.masks, strict=True):
        write_volume(directory / f"{side}_thyroid.nrrd", mk)
    write_volume(directory / "thyroid_union.nrrd", vols.union)


def _write_figures(log, vols, sides, report, scenario, out: Path) -> Path:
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
    for side, bm, mk in zip(sides, vols.bmode, vols.masks, strict=False):
        img = np.transpose(bm.data, (2, 1, 0))  # [z, y, x] -> [x, y, z]
        mask = np.transpose(mk.data, (2, 1, 0))
        figs[f"Compounded {side} lobe"] = sr.plot_volume_slices(
            img, mask, bm.grid.spacing_mm, figdir / f"{side}_slices.png"
        )
    rel = {k: str(v.relative_to(out)) for k, v in figs.items()}
    sr.write_html(report, rel, out / "report.html")
    return sr.write_markdown(report, rel, out / "report.md").relative_to(out)
