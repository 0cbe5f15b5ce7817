"""``rsv population``: one full scan per neck of a folder of phantoms, a table per neck.

    rsv population DIR [--segmenter oracle|quicknat] [--seed 0] [--corrections both]
                       [--out out/population] [--workers 1] [--json OUT]

DIR holds phantom definitions (``*.yaml``, e.g. written by ``rsv phantom sample``) and, when
the sampler wrote it, ``population.json`` with each neck's strata. Every neck is scanned once,
both lobes, with the same seed (placement and speckle), in memory. Each neck's report is stored
as ``OUT/<neck>.json`` (written atomically), so an interrupted run resumes; a scan the system
ends (a safety stop, no lobe found) is a stored result too, reported as failed. The table gives
per neck: the thyroid volume against its ground truth, each lobe's share on its side of the
midline against the lobe's truth, the ends found and the real-time factor; the summary gives
the largest and mean absolute errors, overall and per stratum.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from rsv_drake.apps.scenario_args import add_scenario_arguments, load_from_args
from rsv_drake.errors import RsvError

DEFAULT_OUT = "out/population"


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "population",
        help="scan every neck of a folder of phantoms once: volume errors per neck and stratum",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("folder", type=Path, help="folder of phantom YAML files (rsv phantom sample)")
    add_scenario_arguments(p)
    p.add_argument("--segmenter", choices=["quicknat", "oracle"], help="default: the scenario's")
    p.add_argument(
        "--corrections", choices=["both", "shadow", "centering", "none"], help="default: both"
    )
    p.add_argument("--seed", type=int, default=0, help="placement and speckle seed of every scan")
    p.add_argument("--out", default=DEFAULT_OUT, help="store directory (resumed)")
    p.add_argument("--workers", type=int, default=1, help="scans run at once (processes)")
    p.add_argument("--json", help="also write the summary and the rows here")
    p.set_defaults(func=_run)


def necks(folder: Path) -> list[tuple[str, Path, list[str]]]:
    """(name, definition file, strata) of every neck in ``folder``, sorted by name."""
    if not folder.is_dir():
        raise RsvError(f"{folder} is not a folder: give one holding phantom YAML files")
    files = sorted(folder.glob("*.yaml"))
    if not files:
        raise RsvError(f"{folder} holds no phantom YAML files: write some with rsv phantom sample")
    strata: dict[str, list[str]] = {}
    index = folder / "population.json"
    if index.is_file():
        try:
            data = json.loads(index.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise RsvError(f"{index} is not readable JSON ({exc}): rewrite or remove it") from None
        for neck in data.get("necks", []):
            if isinstance(neck, dict) and "name" in neck:
                strata[str(neck["name"])] = [str(s) for s in neck.get("strata", [])]
    return [(f.stem, f, strata.get(f.stem, [])) for f in files]


def scan_neck(job: dict) -> tuple[dict, dict]:
    """One neck's scan report (a job of :mod:`rsv_drake.apps.studies.executors`); the scenario
    travels as its YAML (Drake configs do not pickle)."""
    from rsv_drake.apps.studies.repeatability import scan_report
    from rsv_drake.scenario import load_scenario

    scenario = load_scenario(data=job["scenario"])
    scenario.recorder = None  # null does not survive the YAML: the volume is what counts
    scenario.compounder.bmode = False
    return scan_report(scenario, job["seed"]), {}


def neck_row(name: str, strata: list[str], report: dict) -> dict:
    """One table row from a neck's stored report (or its failure)."""
    row = {"name": name, "strata": strata}
    if "error" in report:
        row["failed"] = report["error"]
        return row
    truth = report["ground_truth_lobes_ml"]
    lobes = {}
    for lobe in report["lobes"]:
        side = lobe["side"]
        own = lobe.get("midline_ml")
        lobes[side] = {
            "volume_ml": lobe["volume_ml"],
            "midline_ml": own,
            "truth_ml": truth[side],
            "error_percent": None if own is None else 100.0 * (own / truth[side] - 1.0),
        }
    row.update(
        volume_ml=report["volume_ml"],
        truth_ml=report["ground_truth_ml"],
        error_percent=report["error_percent"],
        lobes=lobes,
        ends_found=report["ends_found"],
        real_time_factor=report["real_time_factor"],
        isthmus_mm=report.get("isthmus_thickness_mm"),
        isthmus_truth_mm=report.get("ground_truth_isthmus_thickness_mm"),
    )
    return row


def summarize(rows: list[dict]) -> dict:
    """Largest and mean absolute errors of the completed scans, overall and per stratum."""
    done = [r for r in rows if "failed" not in r]

    def figures(group: list[dict]) -> dict:
        err = np.array([abs(r["error_percent"]) for r in group])
        lobe = np.array(
            [
                abs(x["error_percent"])
                for r in group
                for x in r["lobes"].values()
                if x["error_percent"] is not None
            ]
        )
        return {
            "necks": len(group),
            "max_abs_error_percent": float(err.max()) if err.size else None,
            "mean_abs_error_percent": float(err.mean()) if err.size else None,
            "max_abs_lobe_error_percent": float(lobe.max()) if lobe.size else None,
        }

    strata = sorted({s for r in rows for s in r["strata"]})
    overall = figures(done)
    overall["completed"] = overall.pop("necks")
    return {
        "necks": len(rows),
        "failed": [r["name"] for r in rows if "failed" in r],
        **overall,
        "strata": {s: figures([r for r in done if s in r["strata"]]) for s in strata},
    }


def _lobe_cell(row: dict, side: str) -> str:
    x = row["lobes"].get(side)
    if x is None or x["midline_ml"] is None:
        return "-"
    return f"{x['truth_ml']:.2f} / {x['midline_ml']:.2f} ({x['error_percent']:+.2f} %)"


def _isthmus_cell(row: dict) -> str:
    truth, measured = row.get("isthmus_truth_mm"), row.get("isthmus_mm")
    if measured is None:
        return "-"
    return f"{'-' if truth is None else f'{truth:.1f}'} / {measured:.1f}"


def table_md(rows: list[dict]) -> str:
    head = (
        "| neck | strata | truth (ml) | volume (ml) | error | right lobe: truth / own side (ml) | "
        "left lobe: truth / own side (ml) | isthmus: definition / measured (mm) | ends | rtf |\n"
        "|---|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for r in rows:
        strata = ", ".join(r["strata"]) or "-"
        if "failed" in r:
            lines.append(f"| {r['name']} | {strata} | FAILED: {r['failed']} |||||||| ")
            continue

        lines.append(
            f"| {r['name']} | {strata} | {r['truth_ml']:.2f} | {r['volume_ml']:.2f} | "
            f"{r['error_percent']:+.2f} % | {_lobe_cell(r, 'right')} | {_lobe_cell(r, 'left')} | "
            f"{_isthmus_cell(r)} | {r['ends_found']} | {r['real_time_factor']:.2f} |"
        )
    return head + "\n".join(lines) + "\n"


def _run(args) -> int:
    from rsv_drake.apps.scan.cli import default_image_source
    from rsv_drake.atomic_files import write_text_atomic
    from rsv_drake.guidance.rules import correction_setting
    from rsv_drake.machine import machine_info
    from rsv_drake.scenario import Oracle, QuickNat, dump_scenario

    if args.workers < 1:
        raise RsvError(f"--workers must be at least 1, got {args.workers}")
    todo = necks(args.folder)
    base = load_from_args(args)
    default_image_source(base)
    if args.segmenter:
        base.segmenter = Oracle() if args.segmenter == "oracle" else QuickNat()
    if args.corrections:
        base.corrections = correction_setting(args.corrections)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    import copy

    scenarios = {}
    for name, path, _ in todo:
        s = copy.deepcopy(base)
        s.phantom = str(path.resolve())
        s.validate()  # a neck that does not load is a setup error, before any scan
        scenarios[name] = dump_scenario(s)
    pending = [name for name, _, _ in todo if not (out / f"{name}.json").is_file()]
    print(f"population: {len(todo)} necks in {args.folder}, {len(pending)} to scan", flush=True)

    def store(name: str, report: dict) -> None:
        text = json.dumps(report, indent=1, default=float) + "\n"
        write_text_atomic(out / f"{name}.json", text, fsync=True)
        r = neck_row(name, [], report)
        if "failed" in r:
            print(f"{name}: FAILED ({r['failed']})", flush=True)
        else:
            print(
                f"{name}: {r['volume_ml']:6.2f} ml of {r['truth_ml']:6.2f}  "
                f"error {r['error_percent']:+6.2f} %  ends {r['ends_found']}",
                flush=True,
            )

    from rsv_drake.apps.studies.executors import LocalPoolExecutor

    jobs = [{"name": n, "scenario": scenarios[n], "seed": args.seed} for n in pending]
    # Ctrl-C or SIGTERM stops the workers too (the executor's), and what was stored stays.
    errors = LocalPoolExecutor(args.workers).run(
        scan_neck, jobs, lambda job, report, _files: store(job["name"], report)
    )
    for job, error in errors:
        raise RsvError(f"the scan of {job['name']} failed unexpectedly: {error}")
    rows = [
        neck_row(name, strata, json.loads((out / f"{name}.json").read_text()))
        for name, _, strata in todo
    ]
    summary = summarize(rows)
    summary["segmenter"] = type(base.segmenter).name
    summary["seed"] = args.seed
    summary["machine"] = machine_info()
    md = table_md(rows)
    write_text_atomic(out / "population.md", md)
    print(md)
    print(json.dumps({k: v for k, v in summary.items() if k != "machine"}, indent=2))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"summary": summary, "necks": rows}, indent=2))
    return 0 if not summary["failed"] else 1
