"""Figures the notebooks show: each function draws on a new matplotlib Figure and returns it.

Contact: the face's contact surface coloured by pressure, force and coupling against tilt.
Imaging: frames with the thyroid mask outlined, the shadow detector's margins on a frame.
Scan: force, mode and events over the steps of a stepped scan; compounded slices against truth.
Hardware: the measured force and the safety supervisor's action of a lockstep run.
"""

from __future__ import annotations

import numpy as np

from rsv_drake.errors import RsvError


def _plt():
    import matplotlib.pyplot as plt

    return plt


def plot_face_pressure(face_P, *, face_width_m: float, face_thickness_m: float, title: str = ""):
    """The face contact surface in the probe frame (x across the face, y along it), by pressure.

    Args:
        face_P: a :class:`~rsv_drake.robot.contact_analysis.ContactPatch` whose vertices are in
            P (:func:`~rsv_drake.robot.contact_analysis.face_patch_in_probe_frame`).
    """
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 2.6))
    w, t = face_width_m * 1e3, face_thickness_m * 1e3
    ax.add_patch(plt.Rectangle((-w / 2, -t / 2), w, t, fill=False, ls="--", color="0.4"))
    if face_P.num_triangles:
        v = face_P.vertices_W * 1e3  # in P (see face_patch_in_probe_frame)
        tpc = ax.tripcolor(
            v[:, 1], v[:, 0], face_P.triangles, face_P.pressures * 1e-3, shading="gouraud"
        )
        fig.colorbar(tpc, ax=ax, label="pressure (kPa)")
    ax.set(xlabel="probe y (mm)", ylabel="probe x (mm)", title=title or "Face contact surface")
    ax.set_xlim(-0.6 * w, 0.6 * w)
    ax.set_ylim(-0.8 * t, 0.8 * t)
    ax.set_aspect("equal")
    fig.tight_layout()
    return fig


def plot_force_vs_tilt(tilts_deg, summaries: list[dict]):
    """Mean contact force, face fraction and coupled elements against tilt (``rsv simulate``
    summaries, one per tilt)."""
    if len(tilts_deg) != len(summaries) or not summaries:
        raise RsvError("plot_force_vs_tilt needs one summary per tilt")
    plt = _plt()
    tilts = np.asarray(tilts_deg, float)
    force = [s["force_n"]["mean"] for s in summaries]
    rms = [s["force_n"]["rms_error"] for s in summaries]
    frac = [s["contact"]["face_fraction"] for s in summaries]
    coupled = [s["contact"]["coupled_elements"] for s in summaries]
    fig, axes = plt.subplots(1, 3, figsize=(11, 3))
    axes[0].errorbar(tilts, force, yerr=rms, marker="o", capsize=3)
    axes[0].axhline(summaries[0]["force_n"]["setpoint"], color="k", ls="--", lw=0.8)
    axes[0].set(xlabel="tilt (deg)", ylabel="force (N)", title="Force (mean, RMS error)")
    axes[1].plot(tilts, frac, marker="o")
    axes[1].set(xlabel="tilt (deg)", ylabel="fraction", title="Face in contact", ylim=(0, 1.05))
    axes[2].plot(tilts, coupled, marker="o")
    axes[2].set(xlabel="tilt (deg)", ylabel="elements", title="Coupled elements (of 128)")
    fig.tight_layout()
    return fig


def plot_frames_with_masks(images, masks, titles):
    """B-mode frames side by side with the thyroid mask outlined in yellow."""
    if not (len(images) == len(masks) == len(titles)) or not images:
        raise RsvError("plot_frames_with_masks needs as many masks and titles as images")
    plt = _plt()
    fig, axes = plt.subplots(1, len(images), figsize=(3.0 * len(images), 3.2), squeeze=False)
    for ax, img, mask, title in zip(axes[0], images, masks, titles, strict=True):
        ax.imshow(img, cmap="gray", vmin=0, vmax=255, aspect="auto")
        if mask is not None and np.any(mask):
            ax.contour(np.asarray(mask, float), levels=[0.5], colors="yellow", linewidths=0.8)
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    fig.tight_layout()
    return fig


def plot_shadow(image, shadow, *, margin_fraction: float, title: str = ""):
    """A frame with the shadow detector's margin strips: red segments are dark (shadow)."""
    plt = _plt()
    img = np.asarray(image)
    rows, cols = img.shape
    width = max(1, int(np.floor(margin_fraction * cols + 1e-9)))
    fig, ax = plt.subplots(figsize=(4, 3.6))
    ax.imshow(img, cmap="gray", vmin=0, vmax=255, aspect="auto")
    for x0, segs in ((0, shadow.left_segments), (cols - width, shadow.right_segments)):
        bounds = np.linspace(0, rows, len(segs) + 1)
        for top, bottom, dark in zip(bounds[:-1], bounds[1:], segs, strict=True):
            color = "tab:red" if dark else "tab:green"
            ax.add_patch(
                plt.Rectangle((x0 - 0.5, top - 0.5), width, bottom - top, color=color, alpha=0.35)
            )
    verdict = f"shadow left {shadow.left}, right {shadow.right}"
    ax.set_title(f"{title}\n{verdict}" if title else verdict, fontsize=9)
    ax.axis("off")
    fig.tight_layout()
    return fig


def plot_scan_steps(steps, *, setpoint_n: float):
    """Force and guidance mode at the end of each step of a stepped scan; events as ticks."""
    if not steps:
        raise RsvError("plot_scan_steps needs at least one step")
    plt = _plt()
    t = np.array([s.t for s in steps])
    modes = [s.mode.value for s in steps]
    names = list(dict.fromkeys(modes))
    fig, axes = plt.subplots(2, 1, figsize=(8, 4), sharex=True)
    axes[0].plot(t, [s.force_n for s in steps], marker=".")
    axes[0].axhline(setpoint_n, color="k", ls="--", lw=0.8)
    axes[0].set(ylabel="force (N)", title="Stepped scan: state at the end of each step")
    axes[1].step(t, [names.index(m) for m in modes], where="post", marker=".")
    axes[1].set_yticks(range(len(names)), names)
    for s in steps:
        for e in s.new_events:
            axes[1].axvline(e["t"], color="tab:red", lw=0.5, alpha=0.5)
    axes[1].set(xlabel="time (s)", ylabel="mode (red: events)")
    fig.tight_layout()
    return fig


def plot_slices_against_truth(image, mask, truth, spacing_mm, *, title: str = ""):
    """Three orthogonal slices through the mask centre: B-mode, mask (yellow), truth (cyan).

    Arrays are indexed [z, y, x] as :class:`~rsv_drake.reconstruction.grid.Volume` data.
    """
    img, m, tr = (np.transpose(np.asarray(a), (2, 1, 0)) for a in (image, mask, truth))
    if not (img.shape == m.shape == tr.shape):
        raise RsvError("image, mask and truth must have the same shape")
    plt = _plt()
    centre = (
        np.round(np.argwhere(m).mean(axis=0)).astype(int) if m.any() else np.array(m.shape) // 2
    )
    sx, sy, sz = spacing_mm
    views = [
        ("x = const", np.s_[centre[0], :, :], (sy, sz)),
        ("y = const", np.s_[:, centre[1], :], (sx, sz)),
        ("z = const", np.s_[:, :, centre[2]], (sx, sy)),
    ]
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.6))
    for ax, (name, sl, (da, db)) in zip(axes, views, strict=True):
        ax.imshow(img[sl].T, cmap="gray", origin="lower", aspect=db / da, vmin=0, vmax=255)
        for arr, color in ((m, "yellow"), (tr, "cyan")):
            if arr[sl].any():
                ax.contour(arr[sl].T.astype(float), levels=[0.5], colors=color, linewidths=0.8)
        ax.set_title(name, fontsize=9)
        ax.axis("off")
    fig.suptitle(title or "Compounded volume (yellow: mask, cyan: ground truth)", fontsize=10)
    fig.tight_layout()
    return fig


def plot_lockstep(result: dict, *, robot_stops_at_s: float | None = None):
    """Measured force and the supervisor's action of a
    :func:`~rsv_drake.apps.lockstep.run_contact_lockstep` run."""
    from rsv_drake.robot.safety_rules import Action

    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(8, 4), sharex=True)
    axes[0].plot(result["t"], result["force_n"], lw=0.8, label="measured (joint torques)")
    axes[0].axhline(result["setpoint_n"], color="k", ls="--", lw=0.8, label="setpoint")
    axes[0].set(ylabel="force (N)", title="Hardware mode against robot-sim (lockstep, memq://)")
    axes[0].legend(fontsize=8)
    axes[1].step(result["action_t"], result["action"], where="post")
    axes[1].set_yticks([a.value for a in Action], [a.name for a in Action])
    axes[1].set(xlabel="time (s)", ylabel="safety action")
    if robot_stops_at_s is not None and np.isfinite(robot_stops_at_s):
        for ax in axes:
            ax.axvline(robot_stops_at_s, color="tab:red", lw=0.8, ls=":")
    fig.tight_layout()
    return fig
