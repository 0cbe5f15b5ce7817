"""Two processes on one LCM bus: ``rsv robot-sim --seed N`` and ``rsv scan --hardware --seed N``.

:func:`run_two_process_scan` starts robot-sim (the arm at the scan's first placement, the
scanner's speckle from the same seed) and the hardware scan as subprocesses (same Python, same
source tree), watches the scan's progress line, optionally sends SIGKILL to robot-sim once the
scan's clock passes ``kill_at_s``, and returns the scan's exit status, its last stderr line, its
report (``report.json``) or stop record (``stopped.json``) and robot-sim's summary. It refuses to
run unless loopback is the only network interface: run it inside
:func:`rsv_drake.apps.two_process.in_namespace_command` (DESIGN.md's networking rule).
"""

from __future__ import annotations

import json
import re
import subprocess
import time
from pathlib import Path

from rsv_drake.apps.two_process import prepare_processes, supervise_client
from rsv_drake.errors import RsvError

_T = re.compile(r"scan: t = +([0-9.]+) s")


def run_two_process_scan(
    out_dir: str | Path,
    *,
    seed: int = 0,
    lobes: tuple[str, ...] = ("right", "left"),
    nominal_placement: bool = False,
    corrections: str = "both",
    kill_at_s: float | None = None,
    weights: str | Path | None = None,
    realtime_rate: float = 1.0,
    max_sim_time_s: float = 240.0,
    status_timeout_s: float = 120.0,
    timeout_s: float = 900.0,
    scan_args: tuple[str, ...] = ("--no-figures",),
    robot_sim_args: tuple[str, ...] = (),
    start_order: str = "robot-first",
    start_delay_s: float = 3.0,
) -> dict:
    """Run robot-sim and ``rsv scan --hardware`` (see the module docstring).

    Args:
        out_dir: a new or empty directory: ``scan/`` (the scan's output), logs and JSON files.
        seed, lobes, nominal_placement: the scan's ``--seed``, ``--lobes`` and
            ``--nominal-placement`` (robot-sim gets the same: it starts where the scan starts).
        corrections: the scan's ``--corrections``.
        kill_at_s: scan time (s) at which robot-sim is killed (SIGKILL); None: not killed.
        weights: the scan's ``--weights`` (default: the shipped weights).
        realtime_rate: robot-sim's pacing (the scan follows the robot's clock).
        max_sim_time_s: the scan's ``--max-sim-time``.
        status_timeout_s: the scan's wait for robot-sim's first status (its start-up).
        timeout_s: wall-clock limit for the whole run (s).
        scan_args: further arguments of ``rsv scan``.
        robot_sim_args: further arguments of ``rsv robot-sim`` (``--driver-rules``, ...).
        start_order: ``robot-first`` (robot-sim, then the scan at once) or ``client-first``
            (the scan, then robot-sim ``start_delay_s`` later, as an operator may start them).

    Returns:
        ``returncode``, ``last_line`` (the scan's last stderr line), ``report`` or ``stopped``
        (None when absent), ``killed`` (scan time and wall time of the kill), ``robot_sim``.
    """
    if start_order not in ("robot-first", "client-first"):
        raise RsvError(f"start_order is robot-first or client-first, got {start_order!r}")
    out, env, rsv = prepare_processes("run_two_process_scan", out_dir)
    common = ["--seed", str(seed), "--lobes", *lobes]
    if nominal_placement:
        common.append("--nominal-placement")
    rs_log = open(out / "robot_sim.log", "w")  # noqa: SIM115 - closed below
    rs_cmd = [
        *rsv,
        "robot-sim",
        *common,
        "--realtime-rate",
        str(realtime_rate),
        "--duration",
        str(max_sim_time_s + status_timeout_s + 30.0),
        "--json",
        str(out / "robot_sim.json"),
        *robot_sim_args,
    ]

    def start_robot_sim():
        return subprocess.Popen(rs_cmd, stdout=rs_log, stderr=subprocess.STDOUT, env=env)

    robot_sim = start_robot_sim() if start_order == "robot-first" else None
    scan_cmd = [
        *rsv,
        "scan",
        "--hardware",
        *common,
        "--out",
        str(out / "scan"),
        "--max-sim-time",
        str(max_sim_time_s),
        "--status-timeout",
        str(status_timeout_s),
        "--corrections",
        corrections,
        *scan_args,
    ]
    if weights is not None:
        scan_cmd += ["--weights", str(weights)]
    t_start = time.perf_counter()
    scan_out = open(out / "scan.stdout", "w")  # noqa: SIM115 - closed below
    # stderr is read here only (by the watcher): a second reader would steal characters.
    scan = subprocess.Popen(scan_cmd, stdout=scan_out, stderr=subprocess.PIPE, env=env, text=True)
    if robot_sim is None:
        time.sleep(start_delay_s)
        robot_sim = start_robot_sim()
    raw, kill = supervise_client(
        scan,
        robot_sim,
        progress=_T,
        kill_at_s=kill_at_s,
        timeout_s=timeout_s,
        t_start=t_start,
        close=(scan_out, rs_log),
    )
    lines = [line.strip() for line in raw if line.strip()]
    killed = {"at_scan_s": kill["at_s"], "wall_s": kill["wall_s"]}
    stdout = (out / "scan.stdout").read_text()
    (out / "scan.log").write_text(stdout + "\n".join(lines) + "\n")
    result = {
        "returncode": scan.returncode,
        "stdout": stdout,
        "last_line": lines[-1] if lines else "",
        "killed": killed,
        "wall_s": time.perf_counter() - t_start,
    }
    for key, path in (
        ("report", out / "scan" / "report.json"),
        ("stopped", out / "scan" / "stopped.json"),
        ("robot_sim", out / "robot_sim.json"),
    ):
        result[key] = json.loads(path.read_text()) if path.exists() else None
    return result
