"""The human report of a scan: figures (PNG) and a Markdown page next to ``report.json``.

Figures: force over time (with the setpoint and the recording intervals), the probe path (top and
side views, coloured by lobe), corrections over time (rotation angle and lateral offset from the
guidance events), frames at the key events (lobe ends, first and last recorded frames), and
orthogonal slices of the compounded volume with the thyroid mask outlined.
"""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import numpy as np

from rsv_drake.recording.sweep_log import SweepLog


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def probe_force_n(log: SweepLog) -> np.ndarray:
    """Contact force pressing along probe z (N), from the logged wrench estimate.

    The wrench is the external wrench [M; F] on the probe at P, expressed in W; the probe presses
    with minus its force along P's z.
    """
    if not log.wrench.size:
        return np.zeros(0)
    R = log.X_WP[:, :3, :3]
    return -np.einsum("nij,ni->nj", R, log.wrench[:, 3:])[:, 2]


def _recording_spans(log: SweepLog) -> list[tuple[float, float]]:
    spans, start = [], None
    for t, rec in zip(log.pose_times, log.pose_recording, strict=True):
        if rec and start is None:
            start = t
        elif not rec and start is not None:
            spans.append((start, t))
            start = None
    if start is not None:
        spans.append((start, float(log.pose_times[-1])))
    return spans


def plot_force(log: SweepLog, setpoint_n: float, path: Path) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 3))
    ax.plot(log.pose_times, probe_force_n(log), lw=0.8, label="measured (from joint torques)")
    ax.axhline(setpoint_n, color="k", ls="--", lw=0.8, label=f"setpoint {setpoint_n:g} N")
    for a, b in _recording_spans(log):
        ax.axvspan(a, b, color="tab:green", alpha=0.12)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("probe force (N)")
    ax.set_title("Contact force (green: recording)")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_probe_path(log: SweepLog, path: Path) -> Path:
    plt = _plt()
    p = log.X_WP[:, :3, 3] * 1e3
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
    for lobe in np.unique(log.pose_lobes):
        sel = log.pose_lobes == lobe
        rec = sel & log.pose_recording
        for ax, (i, j) in zip(axes, [(0, 1), (0, 2)], strict=True):
            ax.plot(p[sel, i], p[sel, j], lw=0.6, color="0.6")
            ax.plot(p[rec, i], p[rec, j], ".", ms=1.5, label=f"lobe {lobe} recorded")
    axes[0].set(xlabel="world x (mm)", ylabel="world y (mm)", title="Probe path, top view")
    axes[1].set(xlabel="world x (mm)", ylabel="world z (mm)", title="Side view")
    axes[0].legend(fontsize=7)
    for ax in axes:
        ax.set_aspect("equal", adjustable="datalim")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def correction_series(events: list[dict]) -> dict[str, list[tuple[float, float]]]:
    """Rotation target (deg) and lateral offset target (mm) over time, from the ``alpha_deg``
    and ``y_corr_mm`` fields of the correction rules' events (event records)."""
    out = {"alpha_deg": [], "y_corr_mm": []}
    for e in events:
        for key, series in out.items():
            if key in e:
                series.append((e["t"], float(e[key])))
    return out


def event_detail(record: dict) -> str:
    """An event record's fields in words (:func:`rsv_drake.events.describe_fields`)."""
    from rsv_drake.events import describe_fields

    return describe_fields({k: v for k, v in record.items() if k not in ("t", "kind", "lobe")})


def plot_corrections(events: list[dict], path: Path) -> Path:
    plt = _plt()
    series = correction_series(events)
    fig, axes = plt.subplots(2, 1, figsize=(8, 3.6), sharex=True)
    for ax, key, label in zip(
        axes, ("alpha_deg", "y_corr_mm"), ("rotation (deg)", "lateral offset (mm)"), strict=True
    ):
        pts = series[key]
        if pts:
            t, v = zip(*pts, strict=True)
            ax.step(t, v, where="post", marker=".")
        ax.set_ylabel(label)
        for e in events:
            if e["kind"] in ("first_end", "second_end"):
                ax.axvline(e["t"], color="tab:red", lw=0.6, ls=":")
    axes[0].set_title("Corrections over time (red: lobe ends)")
    axes[1].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_key_frames(log: SweepLog, path: Path, *, max_frames: int = 8) -> Path:
    """Frames at the key events, with the thyroid mask outlined."""
    plt = _plt()
    picks: list[tuple[str, int]] = []
    for lobe in np.unique(log.frame_lobes):
        idx = log.lobe_frames(lobe)
        if idx.size:
            picks += [(f"lobe {lobe} first", idx[0]), (f"lobe {lobe} middle", idx[idx.size // 2])]
            picks += [(f"lobe {lobe} last", idx[-1])]
    picks = picks[:max_frames] or []
    fig, axes = plt.subplots(1, max(1, len(picks)), figsize=(2.6 * max(1, len(picks)), 3))
    axes = np.atleast_1d(axes)
    for ax, (title, i) in zip(axes, picks, strict=False):
        ax.imshow(log.images[i], cmap="gray", vmin=0, vmax=255, aspect="auto")
        if log.masks[i] is not None and log.masks[i].any():
            ax.contour(log.masks[i], levels=[0.5], colors="yellow", linewidths=0.7)
        ax.set_title(f"{title}\nt={log.frame_times[i]:.2f} s", fontsize=8)
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_volume_slices(
    image: np.ndarray, mask: np.ndarray | None, spacing_mm: tuple[float, float, float], path: Path
) -> Path:
    """Three orthogonal slices through the centre of the mask (or the volume).

    Arrays are indexed [i, j, k] along the volume's x, y, z axes.
    """
    plt = _plt()
    if mask is not None and mask.any():
        centre = np.round(np.argwhere(mask).mean(axis=0)).astype(int)
    else:
        centre = np.array(image.shape) // 2
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.6))
    sx, sy, sz = spacing_mm
    views = [
        ("axial (x = const)", np.s_[centre[0], :, :], (sy, sz)),
        ("coronal (y = const)", np.s_[:, centre[1], :], (sx, sz)),
        ("sagittal (z = const)", np.s_[:, :, centre[2]], (sx, sy)),
    ]
    for ax, (title, sl, (da, db)) in zip(axes, views, strict=True):
        img = image[sl].T
        ax.imshow(img, cmap="gray", origin="lower", aspect=db / da, vmin=0, vmax=255)
        if mask is not None and mask[sl].any():
            ax.contour(mask[sl].T.astype(float), levels=[0.5], colors="yellow", linewidths=0.7)
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def summary_lines(report: dict) -> list[str]:
    """The report's headline numbers as Markdown bullets (``- ...``)."""
    lines = []
    stopped = report.get("stopped")
    if stopped:
        done = ", ".join(stopped.get("complete_lobes") or []) or "none"
        lines.append(
            f"- **Stopped by the safety supervisor** at t = {stopped['stopped_at_s']:.3f} s "
            f"({stopped['cause']}); {stopped['frames_recorded']} frames recorded; lobes "
            f"measured before the stop: {done}"
        )
    vol, gt = report.get("volume_ml"), report.get("ground_truth_ml")
    lines.append(f"- Thyroid volume: **{vol:.2f} ml**" if vol is not None else "- Volume: n/a")
    if gt is not None:
        lines.append(f"- Ground truth: {gt:.2f} ml (error {report.get('error_percent', 0):+.2f} %)")
    if report.get("activity_mbq") is not None:
        lines.append(f"- Radioiodine activity: {report['activity_mbq']:.0f} MBq")
    f = report.get("force_n", {})
    if f:
        lines.append(
            f"- Force while recording: mean {f['mean']:.2f} N, RMS error {f['rms_error']:.3f} N "
            f"about {f['setpoint']:g} N, max {f['max']:.2f} N"
        )
    lines.append(
        f"- Segmenter: {report.get('segmenter')}; corrections: {report.get('corrections')}; "
        f"seed {report.get('seed')}"
    )
    changed = _guidance_changes(report.get("guidance"))
    if changed:
        lines.append(f"- Guidance parameters changed from the defaults: {changed}")
    run = (
        f"- Simulated time {report.get('sim_time_s', 0):.1f} s, wall time "
        f"{report.get('wall_time_s', 0):.1f} s"
    )
    if report.get("machine"):
        from rsv_drake.machine import describe_machine

        run += f" on {describe_machine(report['machine'])}"
    if report.get("code"):
        run += f"; code {report['code']}"
    lines.append(run)
    return lines


def _guidance_changes(guidance: dict | None) -> str:
    """``name=value`` for each guidance parameter that differs from its default."""
    if not guidance:
        return ""
    from rsv_drake.guidance.scan_logic import GuidanceParams

    defaults = dataclasses.asdict(GuidanceParams())
    return ", ".join(
        f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
        for k, v in guidance.items()
        if k in defaults and v != defaults[k]
    )


LOBE_COLUMNS = (
    "lobe",
    "volume (ml)",
    "on its side of the midline (ml)",
    "dropped apart from the lobe (ml)",
    "frames",
    "largest gap between frames / bridged (mm)",
    "sweep file",
)


def gap_not_bridged(lobe: dict) -> bool:
    """Whether a report's lobe entry has a gap between frames wider than its compounding
    bridged (its volume may read low)."""
    gap, reach = lobe.get("largest_frame_gap_mm"), lobe.get("gap_bridged_mm")
    return gap is not None and reach is not None and gap > reach


def _gap_cell(lobe: dict) -> str:
    gap, reach = lobe.get("largest_frame_gap_mm"), lobe.get("gap_bridged_mm")
    if gap is None or reach is None:
        return "-"
    flag = " (wider: may read low)" if gap_not_bridged(lobe) else ""
    return f"{gap:.2f} / {reach:.1f}{flag}"


def _lobe_rows(report: dict) -> list[list]:
    """Per-lobe table cells: volume, the thyroid on its side of the midline, the detached bodies
    cut from its mask, frames, the largest gap between them against what the compounding
    bridged, sweep."""
    return [
        [
            lobe["side"],
            f"{lobe['volume_ml']:.2f}",
            "-" if lobe.get("midline_ml") is None else f"{lobe['midline_ml']:.2f}",
            f"{lobe.get('dropped_ml', 0.0):.2f}",
            lobe["frames"],
            _gap_cell(lobe),
            lobe.get("sweep_file", "-"),
        ]
        for lobe in report.get("lobes", [])
    ]


def write_markdown(report: dict, figures: dict[str, str], path: Path) -> Path:
    """Write the human report: the headline numbers, a per-lobe table, events and figures."""
    lines = ["# Robotic thyroid scan", "", *summary_lines(report)]
    lines += ["", "| " + " | ".join(LOBE_COLUMNS) + " |", "|---" * len(LOBE_COLUMNS) + "|"]
    for row in _lobe_rows(report):
        row[-1] = f"`{row[-1]}`"
        lines.append("| " + " | ".join(str(c) for c in row) + " |")
    lines += ["", "## Figures", ""]
    for title, fig in figures.items():
        lines += [f"### {title}", "", f"![{title}]({fig})", ""]
    lines += ["## Events", "", "| time (s) | lobe | event | detail |", "|---|---|---|---|"]
    for e in report.get("events", []):
        lines.append(f"| {e['t']:.2f} | {e.get('lobe', '')} | {e['kind']} | {event_detail(e)} |")
    path.write_text("\n".join(lines) + "\n")
    return path


def write_json(report: dict, path: Path) -> Path:
    path.write_text(json.dumps(report, indent=2, default=float) + "\n")
    return path


def _html_rows(cells: list[list[str]], header: list[str]) -> str:
    from html import escape

    head = "".join(f"<th>{escape(h)}</th>" for h in header)
    body = "".join(
        "<tr>" + "".join(f"<td>{escape(str(c))}</td>" for c in row) + "</tr>" for row in cells
    )
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def write_html(report: dict, figures: dict[str, str], path: Path) -> Path:
    """Write the report of :func:`write_markdown` as one self-contained HTML page.

    ``figures`` maps titles to PNG paths relative to ``path``'s folder; they are embedded (base64)
    so the page opens anywhere, offline.
    """
    import base64
    from html import escape

    bold = re.compile(r"\*\*(.+?)\*\*")
    bullets = [bold.sub(r"<b>\1</b>", escape(line[2:])) for line in summary_lines(report)]
    items = "".join(f"<li>{b}</li>" for b in bullets)
    lobes = _html_rows(_lobe_rows(report), list(LOBE_COLUMNS))
    figs = []
    for title, rel in figures.items():
        data = base64.b64encode((path.parent / rel).read_bytes()).decode("ascii")
        figs.append(
            f"<h3>{escape(title)}</h3><img alt='{escape(title)}' "
            f"src='data:image/png;base64,{data}'>"
        )
    events = _html_rows(
        [
            [f"{e['t']:.2f}", e.get("lobe", ""), e["kind"], event_detail(e)]
            for e in report.get("events", [])
        ],
        ["time (s)", "lobe", "event", "detail"],
    )
    style = (
        "body{font-family:sans-serif;margin:2em;max-width:72em}"
        "table{border-collapse:collapse}td,th{border:1px solid #bbb;padding:2px 8px}"
        "img{max-width:100%}"
    )
    page = (
        "<!DOCTYPE html><html><head><meta charset='utf-8'><title>Robotic thyroid scan</title>"
        f"<style>{style}</style></head><body><h1>Robotic thyroid scan</h1><ul>{items}</ul>"
        f"{lobes}<h2>Figures</h2>{''.join(figs)}<h2>Events</h2>{events}</body></html>\n"
    )
    path.write_text(page)
    return path
