import numpy as np

from rsv_drake.recording.sweep_log import SweepLogWriter, read_sweep_log
from rsv_drake.report.scan_report import (
    correction_series,
    plot_corrections,
    plot_force,
    plot_key_frames,
    plot_probe_path,
    plot_volume_slices,
    write_markdown,
)


def _log(tmp_path):
    rng = np.random.default_rng(1)
    with SweepLogWriter(tmp_path / "scan") as w:
        for i in range(60):
            img = rng.integers(0, 255, (40, 30), dtype=np.uint8)
            m = np.zeros((40, 30), np.uint8)
            m[10:20, 5:25] = 1
            w.add_frame(i / 30, i // 30, img, m)
        for i in range(400):
            X = np.eye(4)
            X[:3, 3] = [0.5 + i * 1e-4, -0.02 if i < 200 else 0.02, 0.1]
            wrench = np.array([0, 0, 0, 0, 0, -(5 + 0.1 * np.sin(i))])  # probe z = world z
            w.add_pose(i * 0.005, i // 200, X, np.zeros(7), wrench, 50 < i < 350)
        w.add_event(0.5, "rotation", lobe=0, alpha_deg=-5.0)
        w.add_event(0.7, "centering", lobe=0, case="right_only", y_corr_mm=3.2)
        w.add_event(0.9, "first_end", lobe=0, n_steps=-7.0)
    return read_sweep_log(tmp_path / "scan")


def _nonblank(path):
    import matplotlib.image as mpimg

    img = mpimg.imread(path)
    return img.std() > 0.01


def test_figures_render_and_are_not_blank(tmp_path):
    log = _log(tmp_path)
    figs = [
        plot_force(log, 5.0, tmp_path / "force.png"),
        plot_probe_path(log, tmp_path / "path.png"),
        plot_corrections(log.events, tmp_path / "corr.png"),
        plot_key_frames(log, tmp_path / "frames.png"),
    ]
    vol = np.random.default_rng(0).integers(0, 255, (30, 40, 20)).astype(np.uint8)
    mask = np.zeros_like(vol)
    mask[10:20, 10:30, 5:15] = 1
    figs.append(plot_volume_slices(vol, mask, (0.3, 0.3, 0.3), tmp_path / "slices.png"))
    assert all(p.exists() and _nonblank(p) for p in figs)


def test_probe_force_is_minus_wrench_along_probe_z(tmp_path):
    from rsv_drake.report.scan_report import probe_force_n

    f = probe_force_n(_log(tmp_path))
    assert np.allclose(f[:3], 5 + 0.1 * np.sin(np.arange(3)))


def test_correction_series_parses_events(tmp_path):
    s = correction_series(_log(tmp_path).events)
    assert s == {"alpha_deg": [(0.5, -5.0)], "y_corr_mm": [(0.7, 3.2)]}


def test_markdown_has_headline_numbers(tmp_path):
    report = {
        "volume_ml": 29.8,
        "ground_truth_ml": 30.0,
        "error_percent": -0.67,
        "force_n": {"setpoint": 5.0, "mean": 5.01, "rms_error": 0.08, "max": 6.1},
        "lobes": [
            {
                "side": "right",
                "volume_ml": 14.9,
                "midline_ml": 14.5,
                "frames": 300,
                "dropped_ml": 0.25,
                "largest_frame_gap_mm": 0.42,
                "gap_bridged_mm": 1.5,
                "sweep_file": "r.igs.mha",
            },
            {
                "side": "left",
                "volume_ml": 11.0,
                "frames": 120,
                "dropped_ml": 0.0,
                "largest_frame_gap_mm": 6.2,
                "gap_bridged_mm": 1.5,
            },
        ],
        "events": [{"t": 1.0, "kind": "first_end", "lobe": 0}],
        "activity_mbq": None,
    }
    text = write_markdown(report, {"Force": "force.png"}, tmp_path / "r.md").read_text()
    assert (
        "**29.80 ml**" in text
        and "error -0.67 %" in text
        and "| right | 14.90 | 14.50 | 0.25 | 300 | 0.42 / 1.5 |" in text
        and "| left | 11.00 | - | 0.00 | 120 | 6.20 / 1.5 (wider: may read low) |" in text
    )


def test_markdown_names_changed_guidance_and_the_machine(tmp_path):
    import dataclasses

    from rsv_drake.guidance.scan_logic import GuidanceParams
    from rsv_drake.machine import machine_info

    guidance = dataclasses.asdict(GuidanceParams(correction_period_s=0.25))
    report = {"volume_ml": 29.8, "lobes": [], "events": [], "guidance": guidance}
    report |= {"machine": machine_info(), "sim_time_s": 24.0, "wall_time_s": 58.1}
    report |= {"code": "0.1.0+g2270401"}
    text = write_markdown(report, {}, tmp_path / "r.md").read_text()
    assert "Guidance parameters changed from the defaults: correction_period_s=0.25" in text
    assert f"wall time 58.1 s on {machine_info()['cpu']}" in text and "code 0.1.0+g2270401" in text
    report["guidance"] = dataclasses.asdict(GuidanceParams())  # the defaults: no line
    assert (
        "changed from the defaults" not in write_markdown(report, {}, tmp_path / "d.md").read_text()
    )
