"""The notebooks' figures draw what they are given."""

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from rsv_drake.apps.scan.stepper import Step  # noqa: E402
from rsv_drake.errors import RsvError  # noqa: E402
from rsv_drake.guidance.detectors import ShadowResult  # noqa: E402
from rsv_drake.guidance.scan_logic import Mode  # noqa: E402
from rsv_drake.report import explore  # noqa: E402
from rsv_drake.robot.contact_analysis import ContactPatch  # noqa: E402


def _summary(force, frac, coupled):
    return {
        "force_n": {"mean": force, "rms_error": 0.1, "setpoint": 5.0},
        "contact": {"face_fraction": frac, "coupled_elements": coupled},
    }


def test_force_vs_tilt_plots_the_summaries():
    fig = explore.plot_force_vs_tilt([0, 10], [_summary(5.1, 1.0, 128), _summary(4.9, 0.6, 70)])
    a0, a1, a2 = fig.axes
    assert np.allclose(a1.lines[0].get_xydata(), [[0, 1.0], [10, 0.6]])
    assert np.allclose(a2.lines[0].get_ydata(), [128, 70])
    plt.close(fig)
    with pytest.raises(RsvError, match="one summary per tilt"):
        explore.plot_force_vs_tilt([0, 10], [_summary(5, 1, 1)])


def test_face_pressure_colours_the_triangles():
    v = np.array([[0, 0, 0], [0.005, 0, 0], [0, 0.01, 0]], float)
    patch = ContactPatch(v, np.array([1e3, 2e3, 3e3]), np.array([[0, 1, 2]]))
    fig = explore.plot_face_pressure(patch, face_width_m=0.038, face_thickness_m=0.01)
    mesh = fig.axes[0].collections[0]
    assert np.allclose(np.sort(mesh.get_array()), [1.0, 2.0, 3.0])  # kPa
    plt.close(fig)


def test_shadow_strips_mark_dark_segments():
    img = np.full((80, 100), 120, np.uint8)
    shadow = ShadowResult(True, False, (True,) * 4, (False, True, False, False))
    fig = explore.plot_shadow(img, shadow, margin_fraction=0.05)
    rects = fig.axes[0].patches
    assert len(rects) == 8
    red_rgb = matplotlib.colors.to_rgb("tab:red")
    red = [r for r in rects if np.allclose(r.get_facecolor()[:3], red_rgb)]
    assert len(red) == 5 and all(r.get_width() == 5 for r in rects)
    plt.close(fig)


def test_frames_steps_slices_and_errors():
    img = np.zeros((20, 30), np.uint8)
    mask = np.zeros((20, 30), bool)
    mask[5:10, 5:10] = True
    fig = explore.plot_frames_with_masks([img, img], [mask, None], ["a", "b"])
    assert [ax.get_title() for ax in fig.axes] == ["a", "b"]
    plt.close(fig)
    with pytest.raises(RsvError, match="as many masks"):
        explore.plot_frames_with_masks([img], [], ["a"])
    steps = [
        Step(1.0, Mode.SETTLE, "right", 0, 5.0, False, []),
        Step(2.0, Mode.RECORD, "right", 30, 5.1, True, [{"t": 1.5, "kind": "first_end"}]),
    ]
    fig = explore.plot_scan_steps(steps, setpoint_n=5.0)
    assert np.allclose(fig.axes[0].lines[0].get_ydata(), [5.0, 5.1])
    assert [t.get_text() for t in fig.axes[1].get_yticklabels()] == ["settle", "record"]
    plt.close(fig)
    vol = np.zeros((6, 7, 8), np.uint8)
    m = np.zeros_like(vol, bool)
    m[2:4, 2:5, 3:6] = True
    fig = explore.plot_slices_against_truth(vol, m, m, (0.5, 0.5, 0.5))
    assert len(fig.axes) == 3
    plt.close(fig)
    with pytest.raises(RsvError, match="same shape"):
        explore.plot_slices_against_truth(vol, m, m[:3], (1, 1, 1))
