"""Study reports: tables (Markdown or HTML) next to the paper's, box plots (PNG), JSON and CSV.

A report is a list of blocks: ``("h", text)`` headings, ``("p", text)`` paragraphs,
``("table", header, rows)`` and ``("img", caption, path)``; :func:`write_report` renders them as
Markdown (``.md``) or HTML (``.html``). Plots use matplotlib's Agg backend.
"""

from __future__ import annotations

import csv
import html
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from rsv_drake.apps.studies.statistics import format_p


def fmt(value, digits: int = 2) -> str:
    """A number for a table (``-`` for missing)."""
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        if not np.isfinite(value):
            return "-"
        if value != 0 and abs(value) < 10 ** (-digits):
            return f"{value:.2e}"
        return f"{value:.{digits}f}"
    return str(value)


def interval_text(effect: dict | None) -> str:
    """An effect and its interval, ``estimate [low, high]``, or why it has none."""
    if effect is None:
        return "-"
    if effect["estimate"] is None:
        return "not computed"
    if effect["low"] is None:
        return f"{effect['estimate']:.3g} (no interval)"
    return f"{effect['estimate']:.3g} [{effect['low']:.3g}, {effect['high']:.3g}]"


def _method(effect: dict | None) -> str:
    if not effect or not effect["method"]:
        return "-"
    return effect["method"].split(", seed")[0]  # each comparison's seed is in the JSON


def comparison_blocks(analysis: dict) -> list:
    """The comparisons table of a study's analysis (``tests`` in its JSON): per comparison the
    effect with its interval, the test, its raw and Holm-adjusted p-values, and why a test or
    interval was not computed, with the caveats; none without comparisons (one setting)."""
    if not analysis["comparisons"]:
        return []
    rows = []
    for c in analysis["comparisons"]:
        t, e = c["test"], c["effect"]
        notes = [t["not_run"], *t["notes"]]
        if e:
            notes += [e["not_computed"] and f"interval: {e['not_computed']}", *e["notes"]]
        rows.append(
            [
                c["label"],
                e["name"] if e else "-",
                interval_text(e),
                _method(e),
                t["test"],
                "not run" if t["p"] is None else format_p(t["p"]),
                format_p(c["p_holm"]),
                "; ".join(n for n in notes if n) or "-",
            ]
        )
    ran, planned = analysis["family_size"], analysis["family_planned"]
    text = (
        f"Effect sizes with {analysis['confidence']:.0%} intervals; one test per comparison, "
        f"chosen before the data; p-values two-sided, raw and Holm-adjusted over the family of "
        f"the {ran} tests that ran ({planned} planned). A test that the sample sizes or its "
        "assumptions do not allow is not run, and says why."
    )
    return [
        ("h", "Comparisons", 2),
        ("p", text),
        (
            "table",
            [
                "comparison",
                "effect",
                "estimate [95 % CI]",
                "interval",
                "test",
                "p",
                "Holm p",
                "not run / notes",
            ],
            rows,
        ),
    ]


def findings_blocks(findings: dict, paper: dict[str, str], ours: dict[str, str]) -> list:
    """The findings table: per finding the claim, the paper's figures, ours, the verdict and why.

    Args:
        findings: name -> {"claim", "verdict", "why", ...} (:func:`~.statistics.decide`).
        paper: name -> the paper's figures for it.
        ours: name -> our effects for it.
    """
    if not findings:
        return []
    rows = [
        [k, f["claim"], paper.get(k, "-"), ours.get(k, "-"), f["verdict"], f["why"]]
        for k, f in findings.items()
    ]
    return [
        ("h", "The paper's findings here", 2),
        (
            "p",
            "A finding holds when its tests' Holm-adjusted p-values are below 0.05 and its "
            "intervals lie on the claimed side; it does not hold when both show the opposite; "
            "otherwise it is not shown here (too few values, a test not run, or an effect too "
            "small for this many). The paper reports means and SDs but no tests.",
        ),
        ("table", ["finding", "claim", "paper", "ours", "verdict", "why"], rows),
    ]


def run_line(run: dict, counts: str) -> str:
    """The report's sentence on how a run went: executor, machine, wall time and ``counts``."""
    from rsv_drake.machine import describe_machine

    where = ""
    if run.get("machine"):
        # Ray runs the scans on the cluster's nodes; the record is of the machine that ran rsv.
        on = "driver on" if run["executor"] == "ray" else "on"
        where = f" ({on} {describe_machine(run['machine'])})"
    if run.get("cluster"):
        where = f" {cluster_words(run['cluster'])}{where}"
    return f"Executor {run['executor']}{where}; wall time {run['wall_time_s']:.0f} s; {counts}."


def cluster_words(cluster: dict) -> str:
    """A Ray cluster as words: ``at 127.0.0.1:6390, 2 nodes, 2 CPUs, token authentication``."""
    nodes, cpus = cluster["nodes"], cluster["cpus"]
    auth = "token" if cluster["authentication"] == "token" else "no"
    return (
        f"at {cluster['address']}, {nodes} node{'s' * (nodes != 1)}, "
        f"{cpus} CPU{'s' * (cpus != 1)}, {auth} authentication"
    )


def run_blocks(data: dict, counts: Callable[[dict], str], noun: str) -> list:
    """The report's closing blocks on the stored jobs and the run: the lobe scans to look at
    (:func:`review_blocks`), how the run went (:func:`run_line`, ``counts(run)`` saying what it
    ran) and which machines and code versions computed the results (:func:`provenance_line`;
    ``noun`` names them).
    Entries missing from older JSON are left out."""
    blocks = review_blocks(data.get("scans_to_review", {"scans": []}))
    if "run" in data:
        blocks.append(("p", run_line(data["run"], counts(data["run"]))))
    for kind in ("machines", "code"):
        if kind in data:
            blocks.append(("p", provenance_line(data[kind], noun, kind)))
    if len(data.get("runs", [])) > 1:
        blocks.append(("p", runs_line(data["runs"])))
    return blocks


def runs_line(runs: list[dict]) -> str:
    """The runs that filled a store resumed more than once, and their wall time in all."""
    total = sum(r["wall_time_s"] for r in runs)
    stopped = sum(not r.get("finished") for r in runs)
    each = "; ".join(
        f"{r['ended_utc']} {r['wall_time_s']:.0f} s"
        + ("" if r.get("finished") else " (interrupted)")
        for r in runs
    )
    return (
        f"The store was filled by {len(runs)} runs, {total:.0f} s of wall time in all"
        f"{f', {stopped} interrupted' if stopped else ''}: {each}."
    )


_PROVENANCE = {
    "machines": (
        "computed on",
        "a machine not recorded (stored before results named it)",
        "Results from different CPUs can differ in their last bits (numba and OpenBLAS compile "
        "for each CPU's vector unit); rerun on one machine for a bit-exact comparison",
    ),
    "code": (
        "computed by",
        "code not recorded (stored before results named it)",
        "The store mixes code versions: its results compare only if the changes between them "
        "leave the numbers alone",
    ),
}


def provenance_line(counts: dict[str, int], noun: str, kind: str = "machines") -> str:
    """Which machines (``kind="machines"``) or code versions (``"code"``) computed the stored
    results, with a warning when there were several (a run resumed elsewhere or after a change)."""
    verb, unrecorded, warning = _PROVENANCE[kind]
    if not counts:
        return f"No {noun} stored yet."
    named = {(unrecorded if k == "not recorded" else k): n for k, n in counts.items()}
    line = f"{noun.capitalize()} {verb}: " + "; ".join(f"{k} {n}" for k, n in named.items())
    if len([k for k in counts if k != "not recorded"]) > 1:
        line += f". {warning}"
    return line + "."


def review_blocks(review: dict) -> list:
    """Report blocks for :func:`~.jobs.scans_to_review`; none if it lists none."""
    if not review["scans"]:
        return []
    rows = [
        [e["scan"], e["status"], e["volume_ml"], e["dropped_ml"], e["completed"], e["error"]]
        for e in review["scans"]
    ]
    n_bad = sum(e["status"] != "ok" or e["completed"] is False for e in review["scans"])
    text = (
        f"{n_bad} of {review['n_scans']} lobe scans failed or did not complete (listed first, "
        f"with the reason the system gave). {review['n_cut']} had detached bodies cut off their "
        "mask by the largest-body rule"
    )
    if review["n_cut"]:
        text += (
            f" (median {fmt(review['median_cut_ml'])} ml, largest {fmt(review['max_cut_ml'])} "
            "ml); the largest cuts are listed"
        )
    return [
        ("h", "Lobe scans to look at", 2),
        ("p", f"{text}. Each scan's result is scans/scan-<name>-<hash>.json."),
        (
            "table",
            ["scan", "status", "volume (ml)", "cut off (ml)", "completed", "why it failed"],
            rows,
        ),
    ]


def _cell(text: str) -> str:
    """A Markdown table cell: a literal | (as in |error|) must not end the cell."""
    return str(text).replace("|", "\\|")


def _md(blocks: list) -> str:
    out = []
    for b in blocks:
        if b[0] == "h":
            out.append(f"{'#' * b[2] if len(b) > 2 else '##'} {b[1]}\n")
        elif b[0] == "p":
            out.append(f"{b[1]}\n")
        elif b[0] == "table":
            header, rows = b[1], b[2]
            out.append("| " + " | ".join(_cell(h) for h in header) + " |")
            out.append("|" + "|".join("---" for _ in header) + "|")
            out.extend("| " + " | ".join(_cell(fmt(c)) for c in r) + " |" for r in rows)
            out.append("")
        elif b[0] == "img":
            out.append(f"![{b[1]}]({b[2]})\n")
    return "\n".join(out) + "\n"


def _html(blocks: list, title: str) -> str:
    out = [
        f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}"
        "</title><style>table{border-collapse:collapse}td,th{border:1px solid #999;"
        "padding:2px 6px}</style></head><body>"
    ]
    for b in blocks:
        if b[0] == "h":
            lvl = b[2] if len(b) > 2 else 2
            out.append(f"<h{lvl}>{html.escape(b[1])}</h{lvl}>")
        elif b[0] == "p":
            out.append(f"<p>{html.escape(b[1])}</p>")
        elif b[0] == "table":
            out.append("<table><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in b[1]))
            for r in b[2]:
                out.append("<tr>" + "".join(f"<td>{html.escape(fmt(c))}</td>" for c in r))
            out.append("</table>")
        elif b[0] == "img":
            out.append(
                f"<figure><img src='{html.escape(b[2])}'><figcaption>"
                f"{html.escape(b[1])}</figcaption></figure>"
            )
    return "\n".join(out) + "</body></html>\n"


def markdown(blocks: list) -> str:
    """The blocks as Markdown (what ``.md`` reports hold)."""
    return _md(blocks)


def write_report(blocks: list, path: Path, title: str) -> Path:
    """Markdown for ``.md``, HTML for ``.html``."""
    path = Path(path)
    text = _html(blocks, title) if path.suffix == ".html" else _md(blocks)
    path.write_text(text)
    return path


def write_json(data: dict, path: Path) -> Path:
    path = Path(path)
    path.write_text(json.dumps(data, indent=2, default=float) + "\n")
    return path


def write_csv(rows: list[dict], path: Path) -> Path:
    """One row per measurement; columns are the union of the rows' keys (in first-seen order)."""
    path = Path(path)
    keys: list[str] = []
    for r in rows:
        keys.extend(k for k in r if k not in keys)
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    return path


def box_plot(
    groups: dict[str, list],
    path: Path,
    *,
    ylabel: str,
    title: str,
    truth: float | None = None,
    truth_label: str = "ground truth",
) -> Path:
    """Box plot of each group's values (points overlaid), optional horizontal truth line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(groups)
    data = [[v for v in groups[n] if v is not None] for n in names]
    fig, ax = plt.subplots(figsize=(1.6 + 1.5 * len(names), 4.0))
    ax.boxplot([d if d else [np.nan] for d in data], showmeans=True)
    ax.set_xticks(range(1, len(names) + 1), names)
    rng = np.random.default_rng(0)
    for i, d in enumerate(data, start=1):
        ax.plot(i + rng.uniform(-0.12, 0.12, len(d)), d, "o", ms=3, alpha=0.6, color="k")
    if truth is not None:
        ax.axhline(truth, color="tab:red", ls="--", lw=1, label=truth_label)
        ax.legend(loc="best", fontsize=8)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)
