"""Jobs per minute of ``rsv ablation`` on a Ray cluster of 1 and 2 local nodes, and the full
QuickNAT ablation's expected wall time on N nodes.

Inside a private network and process namespace (it starts one for itself with ``unshare``), as a
user would: a token in a temporary HOME's ``~/.ray/auth_token`` (``ray get-auth-token
--generate``), ``ray start --head`` with Ray's defaults (token authentication on) and
``--num-cpus C``, ``rsv ablation ... --executor ray --address 127.0.0.1:6390`` into a fresh
directory, then a worker node (``RAY_AUTH_MODE=token ray start --address ... --num-cpus C``)
and the same ablation into another; then the same on the local pool (``--workers 2C``) as the
reference, every stored result compared with :func:`~rsv_drake.apps.studies.jobs.comparable`
and every mask byte for byte. Prints each command with what rsv printed, jobs per minute for
1 and 2 nodes, the speed-up, and the full ablation (296 QuickNAT lobe scans at
``--scan-s`` seconds per scan per core, default 73.6) on N nodes of ``--cores-per-node`` cores,
assuming the measured two-node efficiency holds.

Run: ``python benchmarks/ray_cluster_scaling.py [--placements P] [--lobes right left]
[--corrections ...] [--cpus-per-node C] [--json OUT]`` (default: the 8 lobe scans of
``--placements 1``, C = 1: one core per node on a 2-core machine).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RAY = Path(sys.executable).parent / "ray"
ADDRESS = "127.0.0.1:6390"
FULL_SCANS = 296  # the paper's ablation: 37 placements x 2 lobes x 4 settings


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--placements", type=int, default=1)
    p.add_argument("--lobes", nargs="+", default=["right", "left"])
    p.add_argument("--corrections", nargs="+", default=["none", "shadow", "centering", "both"])
    p.add_argument("--phantom", help="default: the scenario's (cirs074)")
    p.add_argument("--cpus-per-node", type=int, default=1)
    p.add_argument("--scan-s", type=float, default=73.6, help="QuickNAT lobe scan per core (s)")
    p.add_argument("--cores-per-node", type=int, nargs="+", default=[2, 16, 64])
    p.add_argument("--json", help="write the figures here")
    p.add_argument("--inside", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if not args.inside:
        return _reenter(argv if argv is not None else sys.argv[1:])
    return _measure(args)


def _reenter(argv: list[str]) -> int:
    """Run this script again in its own network and process namespace."""
    from rsv_drake.apps.two_process import in_namespace_command

    cmd = " ".join(shlex.quote(a) for a in [sys.executable, __file__, "--inside", *argv])
    env = dict(os.environ)
    env["PYTHONPATH"] = f"{ROOT}{os.pathsep}{env.get('PYTHONPATH', '')}"
    return subprocess.run(in_namespace_command(cmd, own_processes=True), env=env).returncode


def _measure(args) -> int:
    import matplotlib

    from rsv_drake.apps.studies.ablation import AblationOptions, ablation_jobs
    from rsv_drake.apps.studies.jobs import ResultStore, comparable, job_id
    from rsv_drake.apps.two_process import only_loopback
    from rsv_drake.machine import describe_machine, machine_info

    if not only_loopback():
        print("run this inside a private network namespace (it enters one itself)")
        return 2
    work = Path(tempfile.mkdtemp(prefix="rsv-ray-bench-", dir="/tmp"))
    home = work / "home"
    home.mkdir()
    env = dict(os.environ, HOME=str(home), RAY_USAGE_STATS_ENABLED="0")
    env["MPLCONFIGDIR"] = env.get("MPLCONFIGDIR") or matplotlib.get_configdir()
    env.pop("RAY_AUTH_MODE", None)  # Ray's defaults
    c = args.cpus_per_node
    ablation = ["ablation", "--placements", str(args.placements), "--segmenter", "oracle"]
    # only what differs from rsv's defaults: the default run is the command users type
    if args.lobes != ["right", "left"]:
        ablation += ["--lobes", *args.lobes]
    if args.corrections != ["none", "shadow", "centering", "both"]:
        ablation += ["--corrections", *args.corrections]
    if args.phantom:
        ablation += ["--phantom", args.phantom]
    rsv = [sys.executable, "-m", "rsv_drake.cli"]

    def run(cmd: list[str], extra_env: dict | None = None, show: bool = True) -> float:
        shown = " ".join(f"{k}={v}" for k, v in (extra_env or {}).items())
        line = " ".join(["ray" if a == str(RAY) else a for a in cmd])
        line = line.replace(" ".join(rsv), "rsv")
        print(f"$ {shown + ' ' if shown else ''}{line}", flush=True)
        t0 = time.monotonic()
        r = subprocess.run(cmd, env={**env, **(extra_env or {})}, capture_output=True, text=True)
        wall = time.monotonic() - t0
        if show:
            print(r.stdout, end="", flush=True)
        if r.returncode != 0:
            print(r.stdout[-2000:] + r.stderr[-3000:])
            raise SystemExit(f"failed (exit {r.returncode})")
        return wall

    figures = {"machine": machine_info(), "cpus_per_node": c, "runs": {}}
    try:
        run([str(RAY), "get-auth-token", "--generate"], show=False)
        head = [str(RAY), "start", "--head", "--node-ip-address=127.0.0.1", "--port=6390"]
        run([*head, f"--num-cpus={c}", "--include-dashboard=false"], show=False)
        for nodes in (1, 2):
            if nodes == 2:
                worker = [str(RAY), "start", f"--address={ADDRESS}", f"--num-cpus={c}"]
                run(worker, {"RAY_AUTH_MODE": "token"}, show=False)
            out = work / f"nodes{nodes}"
            cmd = [*rsv, *ablation, "--executor", "ray", "--address", ADDRESS, "--out", str(out)]
            wall = run(cmd)
            data = json.loads((out / "ablation.json").read_text())
            figures["runs"][nodes] = _figures(data, wall, out)
        run([str(RAY), "stop"], show=False)
        ref = work / "local"
        wall = run([*rsv, *ablation, "--workers", str(2 * c), "--out", str(ref)])
        local_data = json.loads((ref / "ablation.json").read_text())
        figures["runs"]["local"] = _figures(local_data, wall, ref)
        scans, _ = ablation_jobs(
            AblationOptions(
                out_dir=ref,
                placements=args.placements,
                segmenter="oracle",
                phantom=args.phantom,
                settings=tuple(args.corrections),
                lobes=tuple(args.lobes),
            )
        )
        local = ResultStore(ref)
        equal = {}
        for nodes in (1, 2):
            other = ResultStore(work / f"nodes{nodes}")
            same = 0
            for job in scans:
                jid = job_id(job)
                a, b = local.result(jid), other.result(jid)
                masks = local.file(jid, "mask.nrrd"), other.file(jid, "mask.nrrd")
                same_mask = (not masks[0].exists() and not masks[1].exists()) or (
                    masks[0].read_bytes() == masks[1].read_bytes()
                )
                same += int(comparable(a) == comparable(b) and same_mask)
            equal[nodes] = same
        figures["equal_to_local"] = equal
    finally:
        subprocess.run([str(RAY), "stop"], env=env, capture_output=True)
        shutil.rmtree(work, ignore_errors=True)

    n = len(scans)
    print(f"\nmachine: {describe_machine(figures['machine'])}")
    rows = ((1, f"1 node ({c} CPU)"), (2, f"2 nodes ({c} CPU each)"), ("local", "local pool"))
    for key, label in rows:
        r = figures["runs"][key]
        same = f"; {equal[key]}/{n} results equal to the local pool's" if key in equal else ""
        print(
            f"{label}: {r['jobs']} lobe scans in {r['wall_s']:.0f} s: {r['jobs_per_min']:.2f} "
            f"jobs/min; median scan {r['median_scan_s']:.0f} s wall, "
            f"{r['median_scan_cpu_s']:.0f} s CPU ({100 * r['median_core_share']:.0f} % of a "
            f"core); load average {r['load_average'][0]:.1f}{same}"
        )
    speedup = figures["runs"][2]["jobs_per_min"] / figures["runs"][1]["jobs_per_min"]
    eff = speedup / 2
    figures["speedup_2_nodes"], figures["efficiency_2_nodes"] = speedup, eff
    print(f"2 nodes / 1 node: {speedup:.2f}x (efficiency {100 * eff:.0f} %)")
    # the scans share nothing but the driver, so on nodes whose cores are their own the full
    # ablation takes whole rounds of scans, one scan per core per round (the last round may be
    # part-full); the measured efficiency is the figure for nodes that share cores, as here
    est = {}
    for cores in args.cores_per_node:
        for nodes in (1, 2, 4, 8, 16):
            rounds = math.ceil(FULL_SCANS / (nodes * cores))
            est[f"{nodes}x{cores}"] = {
                "own_cores_s": rounds * args.scan_s,
                "measured_efficiency_s": rounds * args.scan_s / min(1.0, eff),
            }
    figures["full_quicknat_ablation_s"] = est
    print(
        f"full QuickNAT ablation ({FULL_SCANS} lobe scans at {args.scan_s} s per scan per "
        f"core), minutes; in brackets at the {100 * min(1.0, eff):.0f} % two-node efficiency "
        "measured here:"
    )
    for cores in args.cores_per_node:
        cells = [
            f"{nodes} nodes {est[f'{nodes}x{cores}']['own_cores_s'] / 60:.0f} "
            f"({est[f'{nodes}x{cores}']['measured_efficiency_s'] / 60:.0f})"
            for nodes in (1, 2, 4, 8)
        ]
        print(f"  {cores} cores per node: " + ", ".join(cells))
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=2, default=str) + "\n")
    ok = all(v == n for v in equal.values())
    return 0 if ok else 1


def _figures(data: dict, wall: float, out: Path) -> dict:
    import statistics

    jobs = data["run"]["scans_run"]
    timings = [
        json.loads(f.read_text())["result"]["timing"]
        for f in sorted((out / "scans").glob("scan-*.json"))
    ]
    cpu = [t["cpu_time_s"] for t in timings if "cpu_time_s" in t]
    share = [t["cpu_time_s"] / t["wall_time_s"] for t in timings if t.get("cpu_time_s")]
    return {
        "jobs": jobs,
        "wall_s": wall,  # the whole rsv command: start, join, scans, unions, report
        "rsv_wall_s": data["run"]["wall_time_s"],
        "jobs_per_min": 60.0 * jobs / wall,
        "cluster": data["run"].get("cluster"),
        "load_average": data["run"]["machine"].get("load_average"),
        "median_scan_s": data.get("scan_wall_time_s", {}).get("median"),
        "median_scan_cpu_s": statistics.median(cpu) if cpu else None,
        # how much of a core each scan got: below 1 where other work shared the machine
        "median_core_share": statistics.median(share) if share else None,
    }


if __name__ == "__main__":
    sys.exit(main())
