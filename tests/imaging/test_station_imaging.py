"""Ultrasound through the real station: contact coupling, the shadow detector, label truth.

One closed-loop run per tilt (module fixture, shared): the probe is placed over the right lobe of
cirs074, the force ramps to 5 N and settles (1 s), the probe tilts about its x at 40 deg/s and the
pose is held 0.4 s; the station's last 30 Hz frame is then checked.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator

from rsv_drake.apps.contact_imaging import run_contact_imaging
from rsv_drake.cli import main
from rsv_drake.guidance.detectors import detect_shadow
from rsv_drake.imaging.probe import ProbeConfig, pixel_points_N
from rsv_drake.imaging.synthesizer_system import UltrasoundImageSynthesizer
from rsv_drake.scenario import load_scenario
from rsv_drake.station import MakeStation

pytestmark = pytest.mark.slow

TILTS = (0.0, 20.0, -20.0)
US_PORTS = {"us.image", "us.image_time", "us.label_truth", "us.coupling"}


@pytest.fixture(scope="module")
def runs():
    scenario = load_scenario(scenario_name="Imaging")
    return {
        tilt: run_contact_imaging(
            scenario, settle_s=1.0, tilt_deg=tilt, tilt_rate_deg_s=40.0, hold_s=0.4
        )
        for tilt in TILTS
    }


def _margin_means(image: np.ndarray) -> tuple[float, float]:
    """Mean grey value of the detector's 5 % margin strips (left = column 0 = probe -y)."""
    w = max(1, math.floor(0.05 * image.shape[1]))
    return float(image[:, :w].mean()), float(image[:, -w:].mean())


def test_station_exports_the_scanner_ports_only_when_imaging_is_on():
    def outputs(station):
        return {station.get_output_port(i).get_name() for i in range(station.num_output_ports())}

    assert not outputs(MakeStation(load_scenario())) & US_PORTS
    station = MakeStation(load_scenario(scenario_name="Imaging"))
    assert US_PORTS <= outputs(station)
    ctx = station.CreateDefaultContext()
    assert station.GetOutputPort("us.coupling").Eval(ctx).shape == (192,)


def test_settled_untilted_probe_couples_every_element_and_casts_no_shadow(runs):
    r = runs[0.0]
    assert r.force_n == pytest.approx(5.0, abs=0.1)
    assert 0 <= r.sim_time_s - r.image_time_s < 1 / 30 + 1e-9  # the last 30 Hz frame
    assert r.coupling.min() > 0.99
    shadow = detect_shadow(r.image)
    assert not shadow.left and not shadow.right
    left, right = _margin_means(r.image)
    assert min(left, right) > 0.3 * max(left, right)


@pytest.mark.parametrize(("tilt", "lifted"), [(20.0, "left"), (-20.0, "right")])
def test_20_degree_tilt_uncouples_one_side_and_the_detector_fires_there_only(runs, tilt, lifted):
    r = runs[tilt]
    assert r.force_n == pytest.approx(5.0, abs=0.15)
    left, right = _margin_means(r.image)
    dark, bright = (left, right) if lifted == "left" else (right, left)
    assert dark < 0.05 * bright, (left, right)
    shadow = detect_shadow(r.image)
    assert (shadow.left, shadow.right) == (lifted == "left", lifted == "right")
    # The lifted edge's elements carry no coupling, the other edge's full coupling.
    n = len(r.coupling)
    edge = slice(0, n // 10) if lifted == "left" else slice(n - n // 10, n)
    other = slice(n - n // 10, n) if lifted == "left" else slice(0, n // 10)
    assert r.coupling[edge].max() == 0.0 and r.coupling[other].min() > 0.99
    assert 0.4 < np.mean(r.coupling > 0.5) < 0.9


def test_label_truth_through_the_real_contact_equals_the_phantom_labels(runs):
    # A second synthesizer with the speed-of-sound depth remapping off, fed the station's real
    # settled pose and contact results: us.label_truth is exactly the label volume's nearest
    # voxel at the undeformed pixel centres (pixel_points_N with the indentation it imaged with).
    r = runs[0.0]
    station_synth = r.synthesizer
    imager = dataclasses.replace(
        station_synth.imager, config=ProbeConfig(model_speed_of_sound=False)
    )
    system = UltrasoundImageSynthesizer(
        imager,
        X_WN=load_scenario().neck.X_WN.GetDeterministicValue(),
        probe_geometry_id=station_synth._gid,
        face_thickness_m=0.01,
    )
    ctx = system.CreateDefaultContext()
    system.GetInputPort("probe.pose_true").FixValue(ctx, r.X_WP)
    system.GetInputPort("contact_results").FixValue(ctx, AbstractValue.Make(r.contact_results))
    sim = Simulator(system, ctx)
    sim.AdvanceTo(1e-4)
    labels = system.GetOutputPort("us.label_truth").Eval(sim.get_context())
    points = pixel_points_N(r.X_NP, imager.config, imager.indentation(r.X_NP))
    assert np.array_equal(labels, imager.sampler(points))
    phantom = imager.phantom
    assert np.mean(labels == phantom.labels_at(points)) > 0.99
    assert np.array_equal(system.GetOutputPort("us.coupling").Eval(sim.get_context()), r.coupling)
    # The station's own frame (speed of sound on) shows the same tissues, shifted in depth.
    assert np.mean(r.label_truth == labels) > 0.9


def test_probe_far_off_the_phantom_images_dark_without_error():
    scenario = load_scenario(scenario_name="Imaging")
    station = MakeStation(scenario)
    sim = Simulator(station)
    ctx = sim.get_mutable_context()
    station.GetInputPort("iiwa.torque").FixValue(station.GetMyContextFromRoot(ctx), np.zeros(7))
    sim.AdvanceTo(0.05)  # the arm upright at q = 0, the probe a metre above the neck
    sctx = station.GetMyContextFromRoot(ctx)
    img = station.GetOutputPort("us.image").Eval(sctx)
    assert station.GetOutputPort("us.image_time").Eval(sctx)[0] == pytest.approx(1 / 30)
    assert img.mean() < 1.0
    assert not station.GetOutputPort("us.label_truth").Eval(sctx).any()
    assert not station.GetOutputPort("us.coupling").Eval(sctx).any()


def test_cli_contact_frame(tmp_path):
    out, rep = tmp_path / "contact.png", tmp_path / "contact.json"
    args = ["image", "--contact", "--tilt-deg", "20", "--settle", "1.0", "--tilt-rate", "40"]
    assert main([*args, "--out", str(out), "--json", str(rep)]) == 0
    report = json.loads(rep.read_text())
    assert report["force_n"] == pytest.approx(5.0, abs=0.15)
    assert report["shadow_left"] and not report["shadow_right"]
    assert out.is_file()
    assert main(["image", "--contact", "--yaw-deg", "5", "--out", str(out)]) == 2
