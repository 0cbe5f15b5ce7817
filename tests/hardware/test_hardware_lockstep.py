"""The hardware station against robot-sim over LCM (in-process queue, lockstep): the contact
settles as in the in-process simulation; a silent robot trips the stale-status rules on time;
torques and joints stay within their limits; the recording made until then loads."""

import numpy as np
import pytest

from rsv_drake.apps.contact_experiment import run_contact_experiment
from rsv_drake.apps.hardware_contact import force_statistics
from rsv_drake.apps.lockstep import run_contact_lockstep
from rsv_drake.recording.sweep_log import read_sweep_log
from rsv_drake.robot.safety_rules import Action
from rsv_drake.scenario import load_scenario

SETTLE, KILL, END = 1.5, 2.2, 2.5


@pytest.fixture(scope="module")
def lockstep(tmp_path_factory):
    rec = tmp_path_factory.mktemp("hw") / "recording"
    out = run_contact_lockstep(
        "memq://lockstep", t_end_s=END, robot_stops_at_s=KILL, record_dir=rec
    )
    return out, rec


@pytest.mark.slow
def test_contact_settles_as_in_process(lockstep):
    out, _ = lockstep
    run = run_contact_experiment(load_scenario(), settle_s=SETTLE, hold_s=KILL - SETTLE)
    sim = force_statistics(run.t_force, run.force_measured, after_s=SETTLE, setpoint=5.0)
    hw = out["force_measured_n"]
    assert abs(hw["mean"] - 5.0) < 0.05 and hw["rms_error"] < 0.1
    assert abs(hw["mean"] - sim["mean"]) < 0.05
    assert abs(hw["max"] - sim["max"]) < 0.5  # the first-contact overshoot
    # before the robot went silent nothing tripped
    assert [e for e in out["safety_events"] if e["t"] < KILL] == []


@pytest.mark.slow
def test_silent_robot_trips_stale_status_within_20_ms(lockstep):
    out, _ = lockstep
    st = out["stale_status"]
    assert KILL - 0.01 <= st["last_status_arrival_s"] <= KILL + 0.01
    assert -1e-9 <= st["hold_trip_latency_s"] <= 0.02
    assert -1e-9 <= st["stop_trip_latency_s"] <= 0.02  # at the limit or after it
    kinds = [e["kind"] for e in out["safety_events"]]
    assert kinds == ["safety_hold", "safety_stop"]
    assert out["action"][-1] == Action.STOP


@pytest.mark.slow
def test_torques_and_joints_within_limits(lockstep):
    out, _ = lockstep
    assert out["torque_max_fraction_of_limit"] <= 0.8 + 1e-9  # the controller's clip
    assert out["joint_min_margin_rad"] > 0.035  # never inside the supervisor's margin


@pytest.mark.slow
def test_recording_until_the_trip_is_intact(lockstep):
    out, rec = lockstep
    log = read_sweep_log(rec)
    assert log.ignored_bytes == {"frames": 0, "poses": 0, "events": 0}
    assert log.pose_times.max() >= END - 0.01
    assert np.all(np.diff(log.pose_times) > 0)
    assert [e["kind"] for e in log.events] == ["safety_hold", "safety_stop"]
    # frames from robot-sim (10 Hz) until it went silent, strictly increasing times
    assert out["image_source"] == "station"  # the sim station's synthesizer
    assert len(log.images) >= 0.9 * 10 * KILL and np.all(np.diff(log.frame_times) > 0)
    assert log.frame_times.max() <= KILL + 0.01
    assert out["frames_dropped"] == 0
    assert log.images[-1].dtype == np.uint8 and log.images[-1].ndim == 2
