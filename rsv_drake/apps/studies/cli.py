"""``rsv ablation`` and ``rsv study``: the paper's Table I and Table II studies."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rsv_drake.arguments import seed_argument
from rsv_drake.errors import RsvError
from rsv_drake.guidance.arguments import add_guidance_arguments, guidance_overrides


def cluster_help(command: str) -> str:
    """The --help epilog on running ``rsv COMMAND`` on a Ray cluster."""
    return f"""\
on a Ray cluster (README, "Studies on a Ray cluster"):
  head node:     ray start --head --port=6379
  other nodes:   RAY_AUTH_MODE=token ray start --address=HEAD:6379
  on the head:   rsv {command} --executor ray --address HEAD:6379 --out DIR
  `ray start --head` turns token authentication on when the head has a token
  (~/.ray/auth_token; `ray get-auth-token --generate` writes one, and so does any
  private local Ray). rsv sends the token when the cluster asks for it, from where
  Ray looks: RAY_AUTH_TOKEN, then RAY_AUTH_TOKEN_PATH, then ~/.ray/auth_token;
  RAY_AUTH_MODE is honoured. Every node needs the head's token (`ray get-auth-token`
  on the head prints it). A missing or refused token, or an address where no
  cluster answers, is one line before any scan. Results and the resumable store
  are written under --out on the machine running rsv; the nodes need the same
  rsv_drake and ray==2.60.0 installed, no shared file system.
"""


def _common(p, default_out: str) -> None:
    p.add_argument(
        "--out",
        default=default_out,
        help=f"output directory (default {default_out}); "
        "a rerun with the same options resumes, skipping finished scans",
    )
    p.add_argument("--segmenter", choices=["quicknat", "oracle"], default="quicknat")
    p.add_argument("--weights", help="QuickNAT weights file (default: the shipped weights)")
    p.add_argument("--phantom", help="phantom name or YAML file (default: the scenario's, cirs074)")
    p.add_argument(
        "--seed", type=seed_argument, default=0, help="seeds every placement and operator"
    )
    p.add_argument(
        "--executor",
        choices=["local", "ray"],
        default="local",
        help="local process pool (default) or Ray tasks (see below)",
    )
    p.add_argument(
        "--address",
        help="with --executor ray: a running cluster's head, host:port (the --port of "
        "`ray start --head`, default 6379), auto (the cluster on this machine) or "
        "ray://host:10001 (Ray Client); default: start a private local Ray",
    )
    p.add_argument(
        "--workers",
        type=int,
        help="local: worker processes (default: the CPUs this process may use); "
        "ray: CPUs of a local Ray",
    )
    p.add_argument("--max-sim-time", type=float, default=240.0, help="per lobe scan (s)")
    add_guidance_arguments(p)
    p.add_argument("--format", choices=["md", "html"], default="md", help="report format")
    p.add_argument(
        "--report-only",
        action="store_true",
        help="rebuild the report, JSON and CSV from the results stored in --out, running no "
        "job (give the options of the run that filled it)",
    )
    p.add_argument("--json", help="also copy the JSON result here")
    p.add_argument("--no-progress", action="store_true", help="no progress line on stderr")


def _shared_options(args) -> dict:
    """The options both studies take from the arguments of :func:`_common`."""
    return {
        "out_dir": Path(args.out),
        "segmenter": args.segmenter,
        "phantom": args.phantom,
        "seed": args.seed,
        "max_sim_time_s": args.max_sim_time,
        "guidance": guidance_overrides(args),
        "weights": args.weights,
        "executor": args.executor,
        "workers": args.workers,
        "address": args.address,
        "report_format": args.format,
        "progress": not args.no_progress,
    }


def register(subparsers) -> None:
    a = subparsers.add_parser(
        "ablation",
        help="motion-correction ablation (paper Table I): placements x lobes x 4 settings",
        epilog=cluster_help("ablation"),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    a.add_argument("--placements", type=int, default=37, help="operator placements (paper: 37)")
    a.add_argument(
        "--corrections",
        nargs="+",
        choices=["none", "shadow", "centering", "both"],
        default=["none", "shadow", "centering", "both"],
        help="settings to compare",
    )
    a.add_argument(
        "--lobes",
        nargs="+",
        choices=["right", "left"],
        default=["right", "left"],
        help="lobes per placement (both: per-thyroid volumes)",
    )
    _common(a, "out/ablation")
    a.add_argument(
        "--plan",
        action="store_true",
        help="print the placements each finding needs (power), from the pilot stored in --out "
        "(a run's first placements) and from the paper's effects; runs and writes nothing",
    )
    a.set_defaults(func=_ablation)

    s = subparsers.add_parser(
        "study",
        help="conventional 2D vs robotic volumetry by simulated experts and non-experts "
        "(paper Table II)",
        epilog=cluster_help("study"),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    s.add_argument("--experts", type=int, default=5, help="simulated experts (paper: 5)")
    s.add_argument("--non-experts", type=int, default=7, help="simulated non-experts (paper: 7)")
    s.add_argument("--repetitions", type=int, default=3, help="per method and operator (paper: 3)")
    s.add_argument(
        "--methods",
        nargs="+",
        choices=["conventional", "robotic"],
        default=["conventional", "robotic"],
    )
    _common(s, "out/study")
    s.set_defaults(func=_study)


def _copy_json(data: dict, path: str | None) -> None:
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(data, indent=2, default=float) + "\n")


def _errors(data: dict) -> int:
    errs = data["run"]["job_errors"] if "run" in data else []
    for jid, e in errs[:10]:
        print(f"job {jid} raised {e} (not stored; a rerun retries it)")
    return 1 if errs else 0


def _ablation(args) -> int:
    from rsv_drake.apps.studies.ablation import (
        SETTING_NAMES,
        AblationOptions,
        plan_ablation,
        report_ablation,
        run_ablation,
    )

    if args.plan and args.report_only:
        raise RsvError("--plan and --report-only exclude each other: --plan writes nothing")
    options = AblationOptions(
        placements=args.placements,
        settings=tuple(args.corrections),
        lobes=tuple(args.lobes),
        **_shared_options(args),
    )
    if args.plan:
        return _print_plan(plan_ablation(options), args)
    data = (report_ablation if args.report_only else run_ablation)(options)
    print(f"ground truth {data['ground_truth_ml']:.2f} ml ({data['phantom']}, {data['segmenter']})")
    for k, e in data["summary"].items():
        if e["n"]:
            print(
                f"  {SETTING_NAMES[k]:30s} {e['mean_ml']:6.2f} +/- {e['sd_ml']:5.2f} ml, "
                f"mean |error| {e['mean_abs_error_percent']:5.2f} %, n = {e['n']} "
                f"({e['n_failed']} failed)"
            )
        else:
            print(f"  {SETTING_NAMES[k]:30s} no volume ({e['n_failed']} failed)")
    _print_run(data, f"{args.out}/ablation.{args.format}")
    _copy_json(data, args.json)
    return _errors(data)


def _print_plan(data: dict, args) -> int:
    from rsv_drake.apps.studies.ablation_analysis import power_blocks
    from rsv_drake.apps.studies.report import markdown

    p = data["power"]
    print(f"rsv ablation --plan: {args.out}, {data['segmenter']}, seed {data['seed']}")
    print(markdown(power_blocks(p, heading=False)), end="")
    if p["n_pilot"] < 2:
        print(
            f"The store holds {p['n_pilot']} complete placements: the pilot's effects need at "
            "least 2 (10 for figures worth planning on). Run the pilot with the options of the "
            f"full run, e.g. rsv ablation --placements 10 --out {args.out} "
            f"--segmenter {data['segmenter']} --seed {data['seed']}; the full run reuses its "
            "scans (placement i's seed depends on --seed and i only)."
        )
    return 0


def _print_run(data: dict, report: str) -> None:
    from rsv_drake.machine import describe_machine

    if "run" not in data:  # --report-only
        print(f"report {report} (from the stored results; nothing run)")
        return
    run = data["run"]
    print(f"wall time {run['wall_time_s']:.0f} s; report {report}")
    if run.get("cluster"):
        from rsv_drake.apps.studies.report import cluster_words

        print(f"Ray cluster {cluster_words(run['cluster'])}")
    print(f"machine: {describe_machine(run['machine'])}")


def _study(args) -> int:
    from rsv_drake.apps.studies.study import GROUP_NAMES, StudyOptions, report_study, run_study

    data = (report_study if args.report_only else run_study)(
        StudyOptions(
            group_sizes={"experts": args.experts, "non_experts": args.non_experts},
            repetitions=args.repetitions,
            methods=tuple(args.methods),
            **_shared_options(args),
        )
    )
    print(f"ground truth {data['ground_truth_ml']:.2f} ml ({data['phantom']})")
    for g, by in data["summary"].items():
        for m, e in by.items():
            if e["n"]:
                print(
                    f"  {GROUP_NAMES[g]:12s} {m:12s} {e['mean_ml']:6.2f} +/- {e['sd_ml']:5.2f} ml, "
                    f"mean |error| {e['mean_abs_error_percent']:5.2f} %, n = {e['n']}"
                )
        imp = data["improvement_percent"].get(g)
        if imp is not None:
            print(f"  {GROUP_NAMES[g]:12s} mean error improvement with the robot {imp:.0f} %")
    _print_run(data, f"{args.out}/study.{args.format}")
    _copy_json(data, args.json)
    return _errors(data)
