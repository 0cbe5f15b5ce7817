"""The scan on the hardware station and under the safety layer.

Fast: the oracle is refused on hardware, a missing robot is a one-line error that leaves nothing
behind, robot-sim starts at the scan's first placement. Lockstep (in one process over memq://,
deterministic): the hardware scan diagram against robot-sim; stopping robot-sim mid-sweep trips
the stale-status rules at their limits, the guidance ends the scan with an event, the recording
loads with every safety trip. Two processes in a private network namespace: ``rsv robot-sim`` and
``rsv scan --hardware``, killed mid-sweep (the scan exits 2 with one line naming the stale status
and keeps its recording) and, with the shipped weights, a one-lobe scan whose volume agrees with
the in-process scan of the same seed.
"""

import json
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rsv_drake.errors import RsvError
from rsv_drake.recording.sweep_log import read_sweep_log
from rsv_drake.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[3]
PERIOD = 0.005


def _tiny_weights(path: Path) -> Path:
    """An untrained small QuickNAT: the hardware path needs a network, not a good one."""
    import torch

    from rsv_drake.segmentation.quicknat import QuickNAT
    from rsv_drake.segmentation.weights import save_weights

    torch.manual_seed(0)
    return save_weights(path, QuickNAT(filters=4, kernel=3).eval(), (32, 16))


def test_oracle_is_refused_on_hardware_before_anything_is_written(tmp_path):
    out = tmp_path / "scan"
    with pytest.raises(RsvError, match="oracle segmenter reads the simulation's ground-truth"):
        load_scenario(
            data=f"robot: !LcmIiwa {{lcm_url: 'memq://oracle'}}\n"
            f"ultrasound: !LcmImages {{lcm_url: 'memq://oracle'}}\nsegmenter: !Oracle {{}}\n"
            f"recorder: {{directory: '{out}/recording'}}"
        )
    assert not out.exists()


def test_oracle_on_hardware_is_one_line_on_the_command_line(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "rsv_drake.cli", "scan", "--hardware", "--segmenter", "oracle"]
        + ["--out", str(tmp_path / "s")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
    )
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "us.label_truth" in r.stderr
    assert not (tmp_path / "s").exists()


def test_no_robot_is_one_line_and_leaves_no_recording(tmp_path):
    from rsv_drake.cli import main

    out = tmp_path / "scan"
    weights = _tiny_weights(tmp_path / "w.pt")
    argv = ["scan", "--hardware", "--lcm-url", "memq://nobody", "--image-lcm-url"]
    argv += ["memq://nobody", "--status-timeout", "0.2", "--weights", str(weights)]
    assert main(argv + ["--out", str(out)]) == 2
    assert not (out / "recording").exists()


def test_robot_sim_starts_at_the_scans_first_placement():
    from pydrake.math import RigidTransform

    from rsv_drake.apps.robot_sim import build_robot_sim
    from rsv_drake.hardware.lcm_bus import get_lcm
    from rsv_drake.robot.models import make_controller_plant, probe_face_frame
    from rsv_drake.robot.placement import solve_placement_ik

    scenario = load_scenario(data="random_seed: 5")
    full = scenario.initial_placements()
    left = load_scenario(data="random_seed: 5\nscan: {lobes: [left]}").initial_placements()
    assert np.allclose(left[0].GetAsMatrix4(), full[1].GetAsMatrix4())  # same draw per lobe
    X_WP = full[0]
    six = load_scenario(data="random_seed: 6").initial_placements()[0]
    assert not np.allclose(X_WP.translation(), six.translation())
    rs = build_robot_sim(
        scenario, lcm=get_lcm("memq://placement"), image_rate_hz=0.0, X_WP_init=X_WP
    )
    plant = make_controller_plant(probe=scenario.probe)
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, rs.q_init)
    X_fk: RigidTransform = probe_face_frame(plant).CalcPoseInWorld(ctx)
    assert np.linalg.norm(X_fk.translation() - X_WP.translation()) < 5e-4  # IK tolerance
    assert np.allclose(X_fk.rotation().matrix(), X_WP.rotation().matrix(), atol=2e-3)
    # The configuration the scan computes for its first placement.
    q_app = solve_placement_ik(plant, X_WP, np.asarray(scenario.placement.q_nominal, float))
    assert np.allclose(rs.q_init, q_app)


def _lockstep_scan(tmp_path, url: str, extra: str = ""):
    """The hardware scan diagram of ``rsv scan --hardware`` and robot-sim on one memq queue."""
    from rsv_drake.apps.lockstep import lockstep_scenario, start_lockstep
    from rsv_drake.apps.robot_sim import build_robot_sim
    from rsv_drake.apps.scan.diagram import build_scan
    from rsv_drake.hardware.lcm_bus import get_lcm

    base = load_scenario(
        data=f"""
random_seed: 2
ultrasound: {{rate_hz: 10.0}}
recorder: {{directory: '{tmp_path}/recording'}}
{extra}
"""
    )
    hw = lockstep_scenario(url, base=base)
    rs = build_robot_sim(hw, lcm=get_lcm(url), X_WP_init=hw.initial_placements()[0])
    scan = build_scan(hw)
    sim_rs, sim_c = start_lockstep(rs, scan.diagram, hw)
    return hw, scan, sim_rs, sim_c


@pytest.mark.slow
def test_lockstep_hardware_scan_stops_on_stale_status_and_keeps_its_recording(tmp_path):
    """Robot-sim "dies" 2 s into the scan (during the seek): HOLD after 3 late periods, STOP
    after 100 ms, the guidance ends the scan, every event is in the recording."""
    from rsv_drake.apps.lockstep import advance_lockstep
    from rsv_drake.guidance.scan_logic import Mode
    from rsv_drake.robot.safety_rules import Action

    weights = _tiny_weights(tmp_path / "w.pt")
    hw, scan, sim_rs, sim_c = _lockstep_scan(
        tmp_path, "memq://scan_lockstep", f"segmenter: !QuickNat {{weights: '{weights}'}}"
    )
    assert not scan.ground_truth  # no ground truth on hardware
    stops_at = 2.0
    try:
        advance_lockstep(sim_rs, sim_c, stops_at + 0.5, stops_at)
    finally:
        scan.close()  # the recorder's writes, then the recording
    ctx = sim_c.get_context()
    g_ctx = scan.guidance.GetMyContextFromRoot(ctx)
    state = scan.guidance.GetOutputPort("state").Eval(g_ctx)
    assert state.mode is Mode.ABORTED
    sup = scan.safety.supervisor
    sup_ctx = sup.GetMyContextFromRoot(ctx)
    events = sup.events(sup_ctx)
    last = sup.last_status_arrival(sup_ctx)
    assert stops_at - 0.01 <= last <= stops_at + 0.01
    hold = next(e for e in events if e.time > last and Action[e.get("action")] >= Action.HOLD)
    stop = next(e for e in events if e.get("action") == "STOP")
    # Lockstep: each rule trips at the first supervisor period at (or past) its limit.
    assert 0.0 <= hold.time - last - 3 * PERIOD <= PERIOD + 1e-9
    assert 0.0 <= stop.time - last - 0.1 <= PERIOD + 1e-9
    assert stop.get("causes")[0].startswith("no robot status")
    aborted = next(e for e in state.events if e.kind == "aborted")
    assert aborted.fields == {"safety": "STOP", "mode": "seek_first_end"}
    assert stop.time <= aborted.time <= stop.time + 1 / 30 + 1e-9
    # No further motion commands from the guidance after the abort.
    X_end = scan.guidance.GetOutputPort("probe.pose_desired").Eval(g_ctx)
    assert np.allclose(X_end.GetAsMatrix4(), state.transfer_from)
    log = read_sweep_log(tmp_path / "recording")
    assert log.ignored_bytes == {"frames": 0, "poses": 0, "events": 0}
    kinds = [e["kind"] for e in log.events]
    assert kinds.index("safety_hold") < kinds.index("paused") < kinds.index("safety_stop")
    assert kinds.index("safety_stop") < kinds.index("aborted")
    assert np.all(np.diff([e["t"] for e in log.events]) >= 0)
    assert log.pose_times.max() >= stop.time


# -- two processes in a private network namespace ---------------------------------------------


def _namespace_works() -> str | None:
    from rsv_drake.apps.two_process import in_namespace_command

    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return "unshare or ip is not installed"
    r = subprocess.run(in_namespace_command("true"), capture_output=True, text=True)
    return None if r.returncode == 0 else f"unshare -n failed: {r.stderr.strip()[:120]}"


def _two_process(out: Path, *args: str, timeout: float = 400) -> dict:
    from rsv_drake.apps.two_process import in_namespace_command

    script = ROOT / "tests" / "fixtures" / "scan_two_process.py"
    cmd = shlex.join([sys.executable, str(script), str(out), *args])
    r = subprocess.run(
        in_namespace_command(cmd),
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
    )
    assert r.returncode == 0, r.stdout[-800:] + r.stderr[-1500:]
    return json.loads((out / "summary.json").read_text())


NAMESPACE = _namespace_works()
needs_namespace = pytest.mark.skipif(
    NAMESPACE is not None, reason=f"needs a private network namespace: {NAMESPACE}"
)


@pytest.mark.slow
@needs_namespace
def test_killing_robot_sim_mid_sweep_stops_rsv_scan_with_one_line(tmp_path):
    out = tmp_path / "kill"
    weights = _tiny_weights(tmp_path / "w.pt")
    s = _two_process(
        out,
        *("--lobes", "right", "--kill-at", "2.5", "--weights", str(weights), "--no-in-process"),
        *("--realtime-rate", "0.5"),
    )
    r = s["two_process"]
    assert r["killed"]["at_scan_s"] is not None
    assert r["returncode"] == 2
    assert r["last_line"].startswith("rsv scan: error: scan stopped by the safety supervisor")
    assert "no robot status for 100 ms" in r["last_line"]
    st = r["stopped"]["safety"]["stale_status"]
    assert -1e-9 <= st["stop_trip_latency_s"] <= 0.02
    assert st["hold_trip_latency_s"] is not None and -1e-9 <= st["hold_trip_latency_s"] <= 0.02
    log = read_sweep_log(out / "two_process" / "scan" / "recording")
    assert log.ignored_bytes == {"frames": 0, "poses": 0, "events": 0}
    assert log.pose_times.max() >= r["stopped"]["stopped_at_s"]
    kinds = [e["kind"] for e in log.events]
    assert "safety_stop" in kinds and "aborted" in kinds


@pytest.mark.slow
@needs_namespace
def test_two_process_scan_volume_agrees_with_the_in_process_scan(tmp_path):
    from rsv_drake.segmentation.weights import DEFAULT_WEIGHTS

    if not DEFAULT_WEIGHTS.exists():
        pytest.skip("needs the shipped segmenter weights (rsv train-segmenter --install)")
    # One lobe swept at twice the default speed (a shorter run), straight sweeps from the nominal
    # placement, one sweep (no wide-lobe extra sweeps: uncentred, this lobe's mask spans the view
    # with the isthmus, and the extra sweeps' lengths vary with the link's timing), robot-sim
    # paced at 0.2 of real time (the scan follows its clock): a busy 2-core machine keeps that
    # pace; the in-process scan of the same seed runs after.
    s = _two_process(
        tmp_path / "scan",
        *("--lobes", "right", "--seed", "3", "--nominal-placement", "--corrections", "none"),
        *("--realtime-rate", "0.2"),
        *("--scenario-text", "guidance: {speed_m_per_s: 0.01, wide_fraction: 0}"),
        timeout=600,
    )
    r = s["two_process"]
    assert r["returncode"] == 0, r["last_line"]
    assert r["report"]["completed"] and r["report"]["ends_found"] == [2]
    assert abs(s["volume_difference_percent"]) <= 2.0
    assert r["report"]["force_source"].startswith("estimated from the measured joint torques")
    # The client follows robot-sim's clock: no late status, no trip of any kind. The in-process
    # scan runs the same worker threads with modelled latencies (a mask 40 ms after the worker
    # got its frame: about 5 frames in 6 segmented); the client's worker, on robot-sim's clock
    # at 0.2 of real time, takes nearly every frame, but the image bus may lose a frame when the
    # client is late to read it, so the lobe's frames are the in-process scan's give or take
    # some (measured 182 against 188 in a fresh clone; 186, 201 and 216 in runs beside the
    # in-process scan's 210 of the inline segmenter).
    rep = r["report"]
    assert rep["safety"]["events"] == []
    assert rep["link"]["dropped_frames"] <= 0.01 * rep["link"]["frames_received"]
    frames, ref = rep["lobes"][0]["frames"], s["in_process"]["lobes"][0]["frames"]
    assert abs(frames - ref) <= 0.2 * ref, (frames, ref)
    seg = rep["link"]["segmenter"]
    assert seg["frames_not_segmented"] <= 0.02 * seg["frames_seen"]
    loop = rep["link"]["status_loop"]
    assert loop["commands"] > 0 and loop["first_command_after_first_status_s"] >= 0.25
