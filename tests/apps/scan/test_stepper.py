"""The scan advanced by hand."""

import pytest

from rsv_drake.apps.scan.stepper import ScanStepper, quick_guidance
from rsv_drake.errors import RsvError
from rsv_drake.guidance.scan_logic import GuidanceParams, Mode


def test_quick_guidance_is_faster_and_takes_overrides():
    q, d = quick_guidance(lift_m=0.02), GuidanceParams()
    assert q.speed_m_per_s > d.speed_m_per_s and q.presence_window_s < d.presence_window_s
    assert q.lift_m == 0.02
    with pytest.raises(RsvError, match="no field 'speed'"):
        quick_guidance(speed=1.0)


@pytest.mark.slow
def test_stepper_advances_and_reports_state(tmp_path):
    s = ScanStepper(tmp_path / "s", lobes=("right",), seed=3, guidance=quick_guidance())
    first = s.advance(0.25)
    assert first.t == pytest.approx(0.25) and first.mode is Mode.SETTLE
    step = s.advance(0.75)
    assert step.t == pytest.approx(1.0) and step.lobe == "right"
    assert step.mode in (Mode.SETTLE, Mode.SEEK_FIRST_END)
    assert abs(step.force_n - 5.0) < 1.0  # the force ramp is over (0.5 s)
    image, mask = s.frame()
    assert image.shape == s.scan.geometry.shape and mask.shape == image.shape and mask.any()
    with pytest.raises(RsvError, match="must be > 0 s"):
        s.advance(0.0)
    log = s.close()
    assert len(log.pose_times) > 100 and s.closed
    with pytest.raises(RsvError, match="recording is closed"):
        s.advance(0.1)
    with pytest.raises(RsvError, match="already holds a recording"):
        ScanStepper(tmp_path / "s", lobes=("right",))
