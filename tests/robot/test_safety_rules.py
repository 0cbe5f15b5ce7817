import numpy as np

from rsv_drake.robot.safety_rules import Action, SafetyInputs, SafetyLimits, evaluate_safety

LIM = SafetyLimits(
    workspace_min_m=[0.3, -0.2, 0.0],
    workspace_max_m=[0.8, 0.2, 0.4],
    joint_lower_rad=[-2.0] * 7,
    joint_upper_rad=[2.0] * 7,
    joint_velocity_limit_rad_s=[1.5] * 7,
)


def _inputs(**kw):
    base = dict(
        time_s=1.0,
        force_n=5.0,
        p_WP=np.array([0.5, 0.0, 0.2]),
        q=np.zeros(7),
        v=np.zeros(7),
        last_status_time_s=1.0,
        last_image_time_s=0.98,
    )
    base.update(kw)
    return SafetyInputs(**base)


def test_nominal_is_quiet():
    assert evaluate_safety(_inputs(), LIM).action is Action.NONE


def test_force_thresholds():
    assert evaluate_safety(_inputs(force_n=15.1), LIM).action is Action.RETRACT
    assert evaluate_safety(_inputs(force_n=14.9), LIM).action is Action.NONE
    v = evaluate_safety(_inputs(force_n=25.5), LIM)
    assert v.action is Action.STOP and "stop limit" in v.causes[0]
    assert evaluate_safety(_inputs(force_n=np.nan), LIM).action is Action.STOP


def test_stale_status_hold_then_stop():
    assert evaluate_safety(_inputs(last_status_time_s=1.0 - 0.012), LIM).action is Action.NONE
    assert evaluate_safety(_inputs(last_status_time_s=1.0 - 0.016), LIM).action is Action.HOLD
    assert evaluate_safety(_inputs(last_status_time_s=1.0 - 0.101), LIM).action is Action.STOP


def test_stale_image_pauses_and_workspace_joints_stop():
    assert evaluate_safety(_inputs(last_image_time_s=0.5), LIM).action is Action.PAUSE
    assert evaluate_safety(_inputs(p_WP=np.array([0.9, 0, 0.2])), LIM).action is Action.STOP
    q = np.zeros(7)
    q[3] = 1.99
    v = evaluate_safety(_inputs(q=q), LIM)
    assert v.action is Action.STOP and "joint 4" in v.causes[0]
    vel = np.zeros(7)
    vel[6] = 1.4
    assert evaluate_safety(_inputs(v=vel), LIM).action is Action.STOP
    assert evaluate_safety(_inputs(external_stop=True), LIM).causes == ("external stop",)


def test_causes_sorted_by_severity():
    v = evaluate_safety(_inputs(force_n=16, last_image_time_s=0.0, external_stop=True), LIM)
    assert v.action is Action.STOP and v.causes[0] == "external stop" and len(v.causes) == 3
