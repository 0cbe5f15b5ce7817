"""A hardware scan is reconstructed with its image source's calibration, not the simulated
probe's: a lockstep scan against robot-sim whose LcmImages claim a calibration 2 mm off, turned
3 degrees and with 0.9 x the pixel spacing compounds to what the same recording compounds to
offline with that calibration, and differs from the default calibration's volume; the PLUS
configuration written beside its sweeps holds that calibration."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix

from rsv_drake.scenario import load_scenario


def _calibration(default: np.ndarray) -> np.ndarray:
    """2 mm along the probe's axis, 3 degrees about its elevation axis, 0.9 x pixel spacing."""
    scale = np.diag([0.9, 0.9, 1.0, 1.0])
    turn = RigidTransform(RotationMatrix.MakeXRotation(np.radians(3.0)), [0.0, 0.0, 2.0])
    return turn.GetAsMatrix4() @ default @ scale


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    from rsv_drake.apps.lockstep import lockstep_scenario, run_scan_lockstep
    from rsv_drake.segmentation.weights import DEFAULT_WEIGHTS

    if not DEFAULT_WEIGHTS.exists():
        pytest.skip("needs the shipped segmenter weights (rsv train-segmenter --install)")
    tmp = tmp_path_factory.mktemp("calibration")
    base = load_scenario(
        data=f"""
random_seed: 4
ultrasound: {{}}
corrections: []
scan: {{lobes: [right], operator: null}}
guidance: {{step_m: 0.01, speed_m_per_s: 0.015, presence_window_s: 0.4,
           min_frames_in_window: 3, settle_s: 0.5}}
recorder: {{directory: '{tmp}/recording'}}
compounder: {{bmode: false}}
"""
    )
    hw = lockstep_scenario("memq://calibration", base=base)
    default = hw.ultrasound.geometry().image_to_probe_mm
    hw.ultrasound.image_to_probe = [float(v) for v in _calibration(default).ravel()]
    return tmp, hw, default, run_scan_lockstep(hw, image_rate_hz=10.0)  # fewer frames: cheaper


def _offline(scenario, tmp, calibration):
    from rsv_drake.reconstruction.lobes import compound_lobes, lobe_sweeps
    from rsv_drake.recording.sweep_log import read_sweep_log

    sweeps = lobe_sweeps(
        read_sweep_log(tmp / "recording"),
        scenario.X_WN().GetAsMatrix4(),
        sides=["right"],
        images=False,
    )
    return compound_lobes(sweeps, calibration, bmode=False)


@pytest.mark.slow
def test_the_scan_compounds_with_the_image_sources_calibration(scan):
    tmp, hw, default, result = scan
    assert result.completed and result.lobes[0].frames > 40  # 10 frames/s over the lobe
    claimed = hw.ultrasound.geometry().image_to_probe_mm
    same = _offline(hw, tmp, claimed)
    assert np.array_equal(result.volumes.masks[0].data, same.masks[0].data)
    g, h = result.volumes.masks[0].grid, same.masks[0].grid
    assert (g.shape_xyz, g.origin_mm, g.spacing_mm) == (h.shape_xyz, h.origin_mm, h.spacing_mm)
    assert result.lobes[0].volume_ml == pytest.approx(same.lobe_ml[0], abs=0.0)
    other = _offline(hw, tmp, default)
    # 0.9 x the pixel spacing shrinks every cross-section by about 0.81
    assert other.lobe_ml[0] / result.lobes[0].volume_ml > 1.1


@pytest.mark.slow
def test_the_plus_configuration_holds_the_calibration(scan, tmp_path):
    from rsv_drake.apps.scan.outputs import write_scan
    from rsv_drake.reconstruction import read_plus_config

    _, hw, _, result = scan
    report = write_scan(result, tmp_path / "out", figures=False)
    config = read_plus_config(tmp_path / "out" / report["lobes"][0]["plus_config"])
    claimed = hw.ultrasound.geometry().image_to_probe_mm
    assert np.allclose(config.image_to_probe, claimed, rtol=0, atol=1e-12)
