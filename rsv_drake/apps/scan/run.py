"""``run(scenario) -> ScanResult``: a whole robotic scan, as a straight line.

Build the scan diagram (:func:`~rsv_drake.apps.scan.diagram.build_scan`), apply the simulator
configuration, set a random context from the scenario's seed, place the simulated arm (on
hardware it is where the operator left it), initialize (hardware: wait for the robot's first
status, then pace at real time), advance until the guidance is done or the safety supervisor
ended the scan, and collect what the diagram computed: the compounded lobe volumes and their
union, the events, forces and safety trips. Nothing is written here but the crash-safe
recording the scenario's recorder makes; :mod:`~rsv_drake.apps.scan.outputs` writes the report,
PLUS sweeps and volumes, and the studies keep results in memory.

When the supervisor ends the scan (RETRACT or STOP: a force, workspace or joint limit, the robot's
status lost, an external stop) the arm gets ``scan.stop_grace_s`` to retract and the result's
``stopped`` says when and why.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

from rsv_drake.errors import RsvError
from rsv_drake.events import Event
from rsv_drake.guidance.scan_logic import Mode
from rsv_drake.machine import code_version, machine_info
from rsv_drake.robot.safety_rules import Action
from rsv_drake.scenario import Scenario, dump_scenario


@dataclass
class Progress:
    """What a progress callback sees every chunk of the run."""

    t: float  # simulated time (s)
    lobe: str  # the side being scanned
    mode: Mode
    frames_recorded: int  # frames the compounder (or the recorder) took so far
    safety: str  # the supervisor's action name ("" without one)
    lobe_volume_ml: float  # the running volume of the lobe being compounded (ml)


@dataclass
class Stopped:
    """Why and when the safety supervisor ended the scan."""

    stopped_at_s: float
    cause: str  # "<event kind>: <causes>"
    mode_at_stop: str | None
    frames_recorded: int
    volumes_error: str | None = None  # why the complete lobes could not be compounded

    def summary(self) -> str:
        return (
            f"scan stopped by the safety supervisor at t = {self.stopped_at_s:.3f} s "
            f"({self.cause}); {self.frames_recorded} frames recorded until then"
        )


@dataclass
class LobeResult:
    side: str
    frames: int  # frames compounded
    volume_ml: float
    dropped_ml: float  # detached bodies the largest-component rule cut off
    dropped_frames: dict[str, int] = field(default_factory=dict)
    # the scan's thyroid on this lobe's side of N's mid-sagittal plane (ml): the ground truth's
    # per-lobe definition; volume_ml is what the lobe's sweep compounded (its mask holds the
    # isthmus and what it saw of the other lobe)
    midline_ml: float | None = None
    # 1, or 3 when the lobe was wider than the image (two extra sweeps, one to each side)
    sweeps: int = 1
    # the largest gap between consecutive frames compounded (mm) and what the hole filling
    # bridged (widened for gaps up to 5 mm): a wider gap splits the lobe's mask
    largest_gap_mm: float | None = None
    fill_reach_mm: float | None = None


@dataclass
class ScanResult:
    """Everything a scan computed, in memory (:meth:`report` is its JSON form)."""

    scenario: Scenario
    completed: bool  # the guidance finished every lobe
    stopped: Stopped | None  # the safety supervisor ended the scan
    # ScanVolumes: per-lobe masks (and B-mode), union; a stopped scan's: its complete lobes only
    # (None when none was)
    volumes: object | None
    lobes: list[LobeResult]
    events: list[Event]  # guidance and safety, in time order
    safety: dict  # enabled, events (records), and stale_status when the robot went silent
    force_n: dict  # while recording: setpoint, mean, rms_error, max, samples
    force_n_estimated: dict
    force_n_max_whole_scan: float | None
    ground_truth: bool  # force_n is the simulated contact force (else: estimated)
    ends_found: list[int]
    placements_W: list[np.ndarray]  # (4, 4) per lobe
    sim_time_s: float
    wall_time_s: float
    link: dict | None  # hardware: LCM URLs, pacing stalls, image link counters
    frames_recorded: int
    volume_ml: float | None = None
    ground_truth_ml: float | None = None
    ground_truth_of: str = "thyroid"
    error_percent: float | None = None
    isthmus_mm: float | None = None  # anteroposterior thickness at the midline (both lobes)
    activity_mbq: float | None = None
    machine: dict = field(default_factory=dict)
    code: str = ""
    cpu: dict = field(default_factory=dict)  # CPU per simulated second (CpuAccounts.report)
    # simulation: the segmenter's worker (frames seen and segmented, mask latency); hardware:
    # in ``link``
    segmenter_worker: dict | None = None

    @property
    def real_time_factor(self) -> float:
        return self.sim_time_s / max(self.wall_time_s, 1e-9)

    def report(self) -> dict:
        """The ``report.json`` content (JSON-able)."""
        from rsv_drake.guidance.rules import setting_name

        s = self.scenario
        out = {
            "completed": self.completed,
            "volume_ml": self.volume_ml,
            "ground_truth_ml": self.ground_truth_ml,
            "ground_truth_of": self.ground_truth_of,
            "error_percent": self.error_percent,
            "lobes": [
                {
                    "side": lobe.side,
                    "frames": lobe.frames,
                    "volume_ml": lobe.volume_ml,
                    "midline_ml": lobe.midline_ml,
                    "sweeps": lobe.sweeps,
                    "dropped_ml": lobe.dropped_ml,
                    "dropped_frames": lobe.dropped_frames,
                    "largest_frame_gap_mm": lobe.largest_gap_mm,
                    "gap_bridged_mm": lobe.fill_reach_mm,
                }
                for lobe in self.lobes
            ],
            "ground_truth_lobes_ml": s.load_phantom().ground_truth()["lobes_ml"],
            "isthmus_thickness_mm": self.isthmus_mm,
            "ground_truth_isthmus_thickness_mm": _isthmus_truth_mm(s.load_phantom()),
            "force_n": self.force_n,
            "force_n_estimated": self.force_n_estimated,
            "force_n_max_whole_scan": self.force_n_max_whole_scan,
            "force_source": "simulated contact (ground truth)"
            if self.ground_truth
            else "estimated from the measured joint torques (hardware has no ground truth)",
            "backend": f"hardware ({s.robot.lcm_url})" if s.hardware else "simulation",
            "corrections": setting_name(s.corrections),
            "guidance": _asdict(s.guidance),
            "segmenter": type(s.segmenter).name,
            "seed": int(s.random_seed),
            "phantom": s.phantom,
            "activity_mbq": self.activity_mbq,
            "ends_found": list(self.ends_found),
            "events": [e.to_record() for e in self.events],
            "safety": self.safety,
            "placements_W": [np.asarray(X).tolist() for X in self.placements_W],
            "sim_time_s": self.sim_time_s,
            "wall_time_s": self.wall_time_s,
            "real_time_factor": self.real_time_factor,
            "machine": self.machine,
            "code": self.code,
            "cpu": self.cpu,
            "scenario": dump_scenario(s),
        }
        if self.link is not None:
            out["link"] = self.link
        else:
            out["segmenter_worker"] = self.segmenter_worker
        if self.stopped is not None:
            out["stopped"] = {
                "stopped_at_s": self.stopped.stopped_at_s,
                "cause": self.stopped.cause,
                "mode_at_stop": self.stopped.mode_at_stop,
                "frames_recorded": self.stopped.frames_recorded,
                "complete_lobes": [lobe.side for lobe in self.lobes],
                "volumes_error": self.stopped.volumes_error,
            }
        return out


def _isthmus_truth_mm(phantom) -> float | None:
    """The definition's isthmus thickness (mm), 0 without an isthmus; None for a phantom
    without a parametric definition (an imported label map)."""
    thyroid = getattr(getattr(phantom, "definition", None), "thyroid", None)
    if thyroid is None or not hasattr(thyroid, "isthmus"):
        return None
    if thyroid.isthmus is None:
        return 0.0
    return float(thyroid.isthmus.thickness_m * thyroid.scale * 1e3)


def _asdict(params) -> dict:
    import dataclasses

    return dataclasses.asdict(params)


def run(
    scenario: Scenario,
    *,
    meshcat=None,
    progress: Callable[[Progress], None] | None = None,
    on_built: Callable | None = None,
) -> ScanResult:
    """Run the scan of ``scenario`` (see the module docstring).

    Args:
        scenario: the run; its ``ultrasound`` must be an image source.
        meshcat: draw the simulated station there (live).
        progress: called with a :class:`Progress` every chunk (0.5 s simulated; 0.1 s on
            hardware).
        on_built: called with the :class:`~rsv_drake.apps.scan.diagram.ScanDiagram` and the
            simulator's context before the run starts (a replay recorder, a test's probe).

    Raises:
        DefinitionError: an impossible scenario.
        RsvError: a setup problem: missing weights, no robot answering (hardware).
    """
    import cv2

    from rsv_drake.apps.scan.diagram import build_scan
    from rsv_drake.timing import CPU

    # OpenCV's own threads would take the core that the loop's thread or a perception worker
    # runs on: the guidance's labelling in two threads costs more CPU than in one (1.07 ms of
    # wall on both cores against 0.69 ms on one, a scan's mask)
    cv2.setNumThreads(1)
    wall0 = time.monotonic()
    scan = build_scan(scenario, meshcat=meshcat)
    CPU.reset()  # this run's accounts (the build's imports and compilations left out)
    cpu0 = time.process_time()
    try:
        simulator = Simulator(scan.diagram)
        ApplySimulatorConfig(scenario.simulator_config, simulator)
        context = simulator.get_mutable_context()
        scan.diagram.SetRandomContext(context, RandomGenerator(int(scenario.random_seed)))
        scan.place_arm(context)
        _select_image_columns(scan, context)
        if on_built is not None:
            on_built(scan, context)
        loop = None
        if scenario.hardware:
            from rsv_drake.hardware.status_loop import status_driven_loop

            loop = status_driven_loop(simulator, scan.station, scenario)
            advance, chunk = loop.advance_to, 0.1
        else:
            simulator.Initialize()
            advance, chunk = simulator.AdvanceTo, 0.5
        t_abort = _advance_until_done(scan, context, advance, chunk, progress)
    finally:
        scan.close()  # the recording, and the threads and sockets of the OpenIGTLink links
    result = collect(scan, context, loop, wall0, t_abort)
    result.cpu = CPU.report(context.get_time(), time.process_time() - cpu0)
    return result


def _select_image_columns(scan, context) -> None:
    """A simulated scanner with ``image_columns: consumed`` synthesizes only the columns the
    correction rules read."""
    from rsv_drake.guidance.rules import consumed_image_columns
    from rsv_drake.imaging.synthesizer_system import SimUltrasound

    us = scan.scenario.ultrasound
    if not (isinstance(us, SimUltrasound) and us.image_columns == "consumed"):
        return
    synth = scan.station.GetSubsystemByName("ultrasound")
    n_cols = scan.geometry.shape[1]
    synth.set_image_columns(
        synth.GetMyMutableContextFromRoot(context),
        consumed_image_columns(scan.scenario.corrections, n_cols),
    )


def _advance_until_done(scan, context, advance, chunk: float, progress) -> float | None:
    """Advance in chunks until the scan is finished (:func:`scan_finished`) or the time limit;
    returns the time of the abort (None: no abort)."""
    plan = scan.scenario.scan
    g_ctx = scan.guidance.GetMyContextFromRoot(context)
    t_abort = None
    while context.get_time() < plan.max_sim_time_s:
        advance(min(plan.max_sim_time_s, context.get_time() + chunk))
        if progress is not None:
            state = scan.guidance.GetOutputPort("state").Eval(g_ctx)
            progress(_progress(scan, context, state))
        done, t_abort = scan_finished(scan, context, t_abort)
        if done:
            break
    return t_abort


def scan_finished(scan, context, t_abort: float | None) -> tuple[bool, float | None]:
    """Whether the scan is over: the guidance is done, or ``scan.stop_grace_s`` has passed
    since it aborted (the override's time to retract). Returns it with the abort's time."""
    g = scan.guidance
    mode = g.GetOutputPort("state").Eval(g.GetMyContextFromRoot(context)).mode
    if mode is Mode.DONE:
        return True, t_abort
    if mode is Mode.ABORTED:
        t_abort = context.get_time() if t_abort is None else t_abort
        return context.get_time() >= t_abort + scan.scenario.scan.stop_grace_s, t_abort
    return False, t_abort


def _progress(scan, context, state) -> Progress:
    lobes = scan.scenario.scan.lobes
    action = ""
    if scan.safety is not None:
        sup = scan.safety.supervisor
        value = sup.GetOutputPort("action").Eval(sup.GetMyContextFromRoot(context))[0]
        action = Action(int(value)).name
    c_ctx = scan.compounder.GetMyContextFromRoot(context)
    lobe_ml = float(scan.compounder.GetOutputPort("lobe_volume_ml").Eval(c_ctx)[0])
    return Progress(
        t=context.get_time(),
        lobe=lobes[min(state.lobe, len(lobes) - 1)],
        mode=state.mode,
        frames_recorded=_frames_recorded(scan, context),
        safety=action,
        lobe_volume_ml=lobe_ml,
    )


def _frames_recorded(scan, context) -> int:
    """Frames the compounder took so far (the recorder's, where there is one)."""
    if scan.recorder is not None:
        return scan.recorder.writer.frames_written
    c = scan.compounder
    return int(c.compounding(c.GetMyContextFromRoot(context)).frames_inserted)


def force_stats(force: np.ndarray, setpoint: float) -> dict:
    """Mean, rms error about the setpoint, max and count of a force series (N)."""
    if force.size == 0:
        return {"setpoint": setpoint, "mean": None, "rms_error": None, "max": None, "samples": 0}
    return {
        "setpoint": setpoint,
        "mean": float(force.mean()),
        "rms_error": float(np.sqrt(np.mean((force - setpoint) ** 2))),
        "max": float(force.max()),
        "samples": int(force.size),
    }


def collect(scan, context, loop, wall0: float, t_abort: float | None) -> ScanResult:
    """The :class:`ScanResult` of a scan diagram's context after the run (``loop``: the
    hardware run's :class:`~rsv_drake.hardware.status_loop.StatusDrivenLoop`, for the link
    summary; ``wall0``: its ``time.monotonic()`` start)."""
    scenario = scan.scenario
    lobes = scenario.scan.lobes
    state = scan.guidance.GetOutputPort("state").Eval(scan.guidance.GetMyContextFromRoot(context))
    safety = _safety_summary(scan, context)
    safety_events = (
        []
        if scan.safety is None
        else scan.safety.supervisor.events(scan.safety.supervisor.GetMyContextFromRoot(context))
    )
    events = sorted(list(state.events) + safety_events, key=lambda e: e.time)
    recording = scan.logs["recording"].FindLog(context).data()[0] > 0.5
    force = scan.logs["force"].FindLog(context).data()[0]
    estimated = scan.logs["force_estimated"].FindLog(context).data()[0]
    setpoint = scenario.controller.force_setpoint_n
    frames = _frames_recorded(scan, context)
    result = ScanResult(
        scenario=scenario,
        completed=state.mode is Mode.DONE,
        stopped=_stopped(state, safety, events, frames, context.get_time())
        if state.mode is Mode.ABORTED
        else None,
        volumes=None,
        lobes=[],
        events=events,
        safety=safety,
        force_n=force_stats(force[recording], setpoint),
        force_n_estimated=force_stats(estimated[recording], setpoint),
        force_n_max_whole_scan=float(force.max()) if force.size else None,
        ground_truth=scan.ground_truth,
        ends_found=list(state.ends_found),
        placements_W=[X.GetAsMatrix4() for X in scan.placements_W],
        sim_time_s=context.get_time(),
        wall_time_s=0.0,
        link=_link_summary(scan, context, loop) if scenario.hardware else None,
        segmenter_worker=None if scenario.hardware else scan.segmenter.background_summary(),
        frames_recorded=frames,
        machine=machine_info(),
        code=code_version(),
    )
    if result.stopped is None:
        _add_volumes(result, scan, context, lobes)
    else:
        # the lobes whose recording ended (their second end) before the stop are measured; a
        # failure to compound them must not cost the stop's own report
        complete = [i for i, n in enumerate(state.ends_found) if n >= 2]
        try:
            _add_volumes(result, scan, context, lobes, only=complete)
        except RsvError as exc:
            result.volumes, result.lobes = None, []
            result.stopped.volumes_error = str(exc)
    result.wall_time_s = time.monotonic() - wall0
    return result


def _add_volumes(result: ScanResult, scan, context, lobes, only: list[int] | None = None) -> None:
    """The Compounder's volumes, the ground truth and the error, and the activity of the
    scenario's dose. ``only``: a stopped scan's complete lobes (indices): their volumes, and
    the thyroid's only when every lobe is among them."""
    from rsv_drake.reconstruction.lobes import require_lobe_frames

    scenario = scan.scenario
    c_ctx = scan.compounder.GetMyContextFromRoot(context)
    if only is not None and not only:
        return
    taken = set(scan.compounder.compounding(c_ctx).lobes)
    for i, side in enumerate(lobes):
        if only is None and i not in taken:  # the time limit ended the scan before this lobe
            require_lobe_frames(side, 0)
    vols = scan.compounder.volumes(c_ctx, only)
    result.volumes = vols
    order = list(lobes)
    if only is not None:
        lobes = [lobes[i] for i in sorted(only)]
    for i, side in enumerate(lobes):
        index = order.index(side)
        result.lobes.append(
            LobeResult(
                side=side,
                sweeps=1 + sum(e.kind == "extra_sweep" and e.lobe == index for e in result.events),
                frames=int(vols.frames[i]),
                volume_ml=float(vols.lobe_ml[i]),
                dropped_ml=float(vols.dropped_ml[i]),
                dropped_frames=dict(vols.dropped_frames[i]),
                midline_ml=vols.midline_ml.get(side),
                largest_gap_mm=vols.largest_gap_mm[i] if vols.largest_gap_mm else None,
                fill_reach_mm=vols.fill_reach_mm[i] if vols.fill_reach_mm else None,
            )
        )
    if only is not None and len(lobes) < len(scenario.scan.lobes):
        return  # the thyroid was not measured
    truth = scenario.load_phantom().ground_truth()
    everything = set(lobes) == {"right", "left"}
    truth_ml = (
        truth["thyroid_ml"] if everything else float(sum(truth["lobes_ml"][side] for side in lobes))
    )
    result.isthmus_mm = vols.isthmus_mm
    result.volume_ml = float(vols.volume_ml)
    result.ground_truth_ml = float(truth_ml)
    result.ground_truth_of = "thyroid" if everything else f"{'+'.join(lobes)} lobe"
    result.error_percent = 100.0 * (result.volume_ml / truth_ml - 1.0)
    if scenario.dose is not None:
        from rsv_drake.reconstruction import marinelli_activity_mbq

        d = scenario.dose
        result.activity_mbq, _ = marinelli_activity_mbq(
            result.volume_ml, d.dose_gy, d.uptake_percent, d.teff_days
        )


def _safety_summary(scan, context) -> dict:
    """The supervisor's events and, when the robot went silent, the stale-status latencies."""
    from rsv_drake.robot.safety_supervisor import stale_status_latencies

    if scan.safety is None:
        return {"enabled": False, "events": []}
    sup = scan.safety.supervisor
    sup_ctx = sup.GetMyContextFromRoot(context)
    events = sup.events(sup_ctx)
    out = {"enabled": True, "events": [e.to_record() for e in events]}
    stale = stale_status_latencies(events, sup.last_status_arrival(sup_ctx), scan.safety.limits)
    if stale is not None:
        out["stale_status"] = stale
    return out


def _link_summary(scan, context, loop) -> dict:
    """Hardware: the LCM URLs, the status loop's figures (latency, command periods, the
    client's lead over the robot's clock) and the image link's counters."""
    scenario = scan.scenario
    st_ctx = scan.station.GetMyContextFromRoot(context)
    link = {
        "lcm_url": scenario.robot.lcm_url,
        "image_source": type(scenario.ultrasound).__name__,
        "image_lcm_url": getattr(scenario.ultrasound, "lcm_url", None),
        "status_loop": None if loop is None else loop.summary(),
        "segmenter": scan.segmenter.background_summary(),
    }
    for name in ("us.frames_received", "us.dropped_frames", "us.link_disconnects"):
        if scan.station.HasOutputPort(name):
            link[name.split(".")[1]] = int(scan.station.GetOutputPort(name).Eval(st_ctx)[0])
    return link


def _stopped(state, safety: dict, events: list[Event], frames: int, sim_time: float) -> Stopped:
    trips = [e for e in safety["events"] if Action[e["action"]] >= Action.RETRACT]
    if trips:
        cause = f"{trips[0]['kind']}: {'; '.join(trips[0]['causes'])}"
        t_stop = trips[0]["t"]
    else:
        cause, t_stop = "safety", sim_time
    aborted = next((e for e in reversed(events) if e.kind == "aborted"), None)
    return Stopped(
        stopped_at_s=t_stop,
        cause=cause,
        mode_at_stop=None if aborted is None else aborted.get("mode"),
        frames_recorded=frames,
    )
