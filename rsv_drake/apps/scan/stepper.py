"""The scan diagram stepped by hand: ``Simulator.AdvanceTo`` in increments, state after each.

:class:`ScanStepper` builds what :func:`rsv_drake.apps.scan.run.run` builds for a simulated
scenario (:func:`~rsv_drake.apps.scan.diagram.build_scan`) and lets a caller (the notebooks)
advance it step by step, reading the guidance state, its new events, the contact force, the
running lobe volume and the current frame and mask after each step. It writes only the
crash-safe recording into its output folder; :func:`quick_guidance` are the short settings the
notebooks run under test.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator

from rsv_drake.errors import RsvError
from rsv_drake.guidance.scan_logic import GuidanceParams, Mode


def quick_guidance(**overrides) -> GuidanceParams:
    """Guidance for short runs: 15 mm/s sweeps, 10 mm steps, 0.4 s presence window, 0.5 s settle.

    A one-lobe scan of cirs074 completes in about 11 s of simulated time with these (the paper's
    defaults take minutes); ``overrides`` set further fields.
    """
    params = GuidanceParams(
        step_m=0.01,
        speed_m_per_s=0.015,
        presence_window_s=0.4,
        min_frames_in_window=3,
        settle_s=0.5,
    )
    for name, value in overrides.items():
        if not hasattr(params, name):
            raise RsvError(f"GuidanceParams has no field '{name}'")
        setattr(params, name, value)
    return params


@dataclass
class Step:
    """What one :meth:`ScanStepper.advance` saw at its end."""

    t: float  # simulated time (s)
    mode: Mode
    lobe: str  # side of the current lobe
    frames_recorded: int
    force_n: float  # true contact force along -P z (N)
    recording: bool
    new_events: list[dict]  # guidance events since the previous step: t, kind, lobe, fields
    lobe_volume_ml: float | None = None  # the running volume of the lobe being recorded


class ScanStepper:
    """A simulated scan advanced by hand (see the module docstring).

    Args:
        out_dir: where the recording goes (``out_dir/recording``; made, must not hold one).
        scenario: the scan's scenario (default: the packaged default with the simulated
            scanner); ``lobes``, ``seed``, ``randomize_placement``, ``guidance`` and
            ``segmenter`` override its fields when given.
        lobes: the sides to scan, in order.
        seed: seeds the operator placement and the speckle.
        randomize_placement: place as an operator would (True) or over each lobe centre.
        guidance: guidance parameters.
        meshcat: draw the station there (live while stepping).
        segmenter: ``oracle`` (ground truth labels) or ``quicknat`` (the shipped weights).
    """

    def __init__(
        self,
        out_dir: str | Path,
        *,
        scenario=None,
        scenario_name: str | None = None,
        lobes: tuple[str, ...] | None = None,
        seed: int | None = None,
        randomize_placement: bool | None = None,
        guidance: GuidanceParams | None = None,
        meshcat: Meshcat | None = None,
        segmenter: str | None = "oracle",
    ):
        from rsv_drake.apps.scan.diagram import build_scan
        from rsv_drake.guidance.placement import OperatorModel
        from rsv_drake.recording.recorder import RecorderConfig
        from rsv_drake.scenario import Oracle, QuickNat, SimUltrasound, load_scenario

        self.out_dir = Path(out_dir)
        if (self.out_dir / "recording").exists():
            raise RsvError(f"{self.out_dir} already holds a recording: choose a new folder")
        if scenario is None:
            scenario = load_scenario(scenario_name=scenario_name)
        else:
            scenario = copy.deepcopy(scenario)
        if scenario.hardware:
            raise RsvError("ScanStepper steps the simulated station; the scenario is hardware")
        if scenario.ultrasound is None:
            scenario.ultrasound = SimUltrasound()
        if lobes is not None:
            scenario.scan.lobes = list(lobes)
        if seed is not None:
            scenario.random_seed = seed
        if randomize_placement is not None:
            scenario.scan.operator = OperatorModel() if randomize_placement else None
        if guidance is not None:
            scenario.guidance = guidance
        if segmenter == "oracle":
            scenario.segmenter = Oracle()
        elif segmenter == "quicknat":
            scenario.segmenter = QuickNat()
        scenario.recorder = RecorderConfig(directory=str(self.out_dir / "recording"))
        self.scenario = scenario
        self.lobes = tuple(scenario.scan.lobes)
        self.phantom = scenario.load_phantom()
        self.X_WN = scenario.X_WN()
        self.guidance_params = scenario.guidance
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.scan = build_scan(scenario, meshcat=meshcat)
        self.placements_W = self.scan.placements_W
        self.writer = self.scan.recorder.writer
        self.simulator = Simulator(self.scan.diagram)
        self.context = self.simulator.get_mutable_context()
        self.scan.place_arm(self.context)
        self.simulator.Initialize()
        self._g_ctx = self.scan.guidance.GetMyContextFromRoot(self.context)
        self._events_seen = 0
        self.closed = False

    @property
    def state(self):
        """The guidance's :class:`~rsv_drake.guidance.scan_logic.ScanState` now."""
        return self.scan.guidance.GetOutputPort("state").Eval(self._g_ctx)

    @property
    def finished(self) -> bool:
        return self.state.mode in (Mode.DONE, Mode.ABORTED)

    def advance(self, dt_s: float) -> Step:
        """Advance the simulation by ``dt_s`` (s) and report the state at the end."""
        if self.closed:
            raise RsvError("the scan's recording is closed: build a new ScanStepper")
        if not dt_s > 0:
            raise RsvError(f"a step must be > 0 s, got {dt_s}")
        self.simulator.AdvanceTo(self.context.get_time() + dt_s)
        state = self.state
        new = state.events[self._events_seen :]
        self._events_seen = len(state.events)
        force = self.scan.logs["force"].FindLog(self.context).data()[0]
        g = self.scan.guidance
        return Step(
            t=self.context.get_time(),
            mode=state.mode,
            lobe=self.lobes[min(state.lobe, len(self.lobes) - 1)],
            frames_recorded=self.writer.frames_written,
            force_n=float(force[-1]) if force.size else 0.0,
            recording=bool(g.GetOutputPort("recording").Eval(self._g_ctx)[0] > 0.5),
            new_events=[e.to_record() for e in new],
            lobe_volume_ml=self.lobe_volume_ml(),
        )

    def lobe_volume_ml(self) -> float | None:
        """The running volume of the lobe being recorded (ml; None without online compounding)."""
        c = self.scan.compounder
        if c is None:
            return None
        return float(
            c.GetOutputPort("lobe_volume_ml").Eval(c.GetMyContextFromRoot(self.context))[0]
        )

    def run(self, dt_s: float, *, max_sim_time_s: float) -> list[Step]:
        """Advance in steps of ``dt_s`` until the scan is done (or aborted) or the time limit."""
        steps = []
        while not self.finished and self.context.get_time() < max_sim_time_s - 1e-9:
            steps.append(self.advance(min(dt_s, max_sim_time_s - self.context.get_time())))
        return steps

    def frame(self) -> tuple[np.ndarray, np.ndarray]:
        """The station's current B-mode image (uint8) and the segmenter's mask (bool)."""
        station = self.scan.station
        st_ctx = station.GetMyContextFromRoot(self.context)
        seg_ctx = self.scan.segmenter.GetMyContextFromRoot(self.context)
        image = np.array(station.GetOutputPort("us.image").Eval(st_ctx))
        mask = np.array(self.scan.segmenter.GetOutputPort("thyroid_mask").Eval(seg_ctx), bool)
        return image, mask

    def close(self):
        """Close the recording; returns it read back (a :class:`SweepLog`)."""
        from rsv_drake.recording.sweep_log import read_sweep_log

        if not self.closed:
            self.scan.close()  # the recording, and an OpenIGTLink server's threads
            self.closed = True
        return read_sweep_log(self.out_dir / "recording")
