"""Two processes on one LCM bus: ``rsv robot-sim`` and ``rsv hardware-contact``, optionally
killing robot-sim mid-run; must run inside a private network namespace.

:func:`run_two_process` starts both as subprocesses (same Python, same source tree), watches the
client's progress, optionally sends SIGKILL to robot-sim once the client's time passes
``kill_at_s``, and returns the client's JSON summary with the robot-sim's. It refuses to run
when the network has any interface other than loopback (the DESIGN.md rule: UDP tests live in
``unshare -n``). :func:`in_namespace_command` wraps a command line for that.
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from rsv_drake.errors import RsvError
from rsv_drake.progress import PROGRESS_EVERY_ENV

NAMESPACE_SETUP = "ip link set lo up && ip route add 224.0.0.0/4 dev lo"


def in_namespace_command(command: str, *, own_processes: bool = False) -> list[str]:
    """argv that runs the shell ``command`` in a new network namespace with multicast on lo.

    ``own_processes``: also in a new process namespace, whose first process is the shell: the
    commands in it see only each other (a ``ray stop`` there stops only the Ray it started), and
    the kernel kills whatever is left when the shell ends, or when ``unshare`` is killed
    (SIGKILL, as ``subprocess`` sends at its timeout; ``unshare`` ignores SIGTERM).
    """
    pids = ["--kill-child", "--pid", "--fork", "--mount-proc"] if own_processes else []
    return ["unshare", "-n", *pids, "sh", "-c", f"{NAMESPACE_SETUP} && {command}"]


def only_loopback() -> bool:
    """True when every network interface of this namespace is loopback."""
    return [name for _, name in socket.if_nameindex()] == ["lo"]


def prepare_processes(caller: str, out_dir) -> tuple[Path, dict, list[str]]:
    """Checks and settings shared by the two-process runners: the private-namespace check, the
    output folder (made), the child environment (this checkout first on PYTHONPATH) and the
    ``rsv`` command line of this interpreter."""
    if not only_loopback():
        raise RsvError(
            f"{caller} sends UDP multicast: run it in a private network namespace "
            f"({' '.join(in_namespace_command('...'))})"
        )
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    env[PROGRESS_EVERY_ENV] = "0"  # every progress line: the supervisor reads the clock from it
    return out, env, [sys.executable, "-m", "rsv_drake.cli"]


def run_two_process(
    out_dir: str | Path,
    *,
    settle_s: float = 1.5,
    hold_s: float = 1.5,
    kill_at_s: float | None = None,
    image_rate_hz: float = 30.0,
    record: bool = True,
    timeout_s: float = 120.0,
) -> dict:
    """Run robot-sim and the hardware-mode contact client; see the module docstring.

    Args:
        out_dir: a new or empty directory for the JSON files, logs and the recording.
        settle_s, hold_s: the client's settling and hold times (s).
        kill_at_s: client time (s) at which robot-sim is killed (SIGKILL); None: not killed.
        image_rate_hz: robot-sim's frame rate (0: no frames).
        record: record frames, poses and events in ``out_dir/recording``.
        timeout_s: wall-clock limit for the whole run (s).
    """
    out, env, rsv = prepare_processes("run_two_process", out_dir)
    rs_log = open(out / "robot_sim.log", "w")  # noqa: SIM115 - closed below
    robot_sim = subprocess.Popen(
        [
            *rsv,
            "robot-sim",
            "--duration",
            str(settle_s + hold_s + 30.0),
            "--image-rate",
            str(image_rate_hz),
            "--json",
            str(out / "robot_sim.json"),
        ],
        stdout=rs_log,
        stderr=subprocess.STDOUT,
        env=env,
    )
    client_cmd = [
        *rsv,
        "hardware-contact",
        "--settle",
        str(settle_s),
        "--duration",
        str(hold_s),
        "--json",
        str(out / "client.json"),
    ]
    if record:
        client_cmd += ["--record", str(out / "recording")]
    t_start = time.perf_counter()
    client_out = open(out / "client.stdout", "w")  # noqa: SIM115 - closed below
    # stderr is read by the watcher only: a second reader (communicate) would steal characters.
    client = subprocess.Popen(
        client_cmd, stdout=client_out, stderr=subprocess.PIPE, env=env, text=True
    )
    lines, kill = supervise_client(
        client,
        robot_sim,
        progress=re.compile(r"t = +([0-9.]+) /"),
        kill_at_s=kill_at_s,
        timeout_s=timeout_s,
        t_start=t_start,
        close=(client_out, rs_log),
    )
    killed = {"at_client_s": kill["at_s"], "wall": kill["wall_s"]}
    stdout = (out / "client.stdout").read_text()
    (out / "client.log").write_text(stdout + "".join(lines))
    if client.returncode != 0:
        raise RuntimeError(f"hardware-contact exited {client.returncode}: {''.join(lines)[-600:]}")
    result = {"client": json.loads((out / "client.json").read_text()), "killed": killed}
    rs_json = out / "robot_sim.json"
    result["robot_sim"] = json.loads(rs_json.read_text()) if rs_json.exists() else None
    return result


def supervise_client(
    client: subprocess.Popen,
    robot_sim: subprocess.Popen,
    *,
    progress: re.Pattern,
    kill_at_s: float | None,
    timeout_s: float,
    t_start: float,
    close=(),
) -> tuple[list[str], dict]:
    """Wait for ``client`` against ``robot_sim``; SIGKILL robot-sim once the client's progress
    time (``progress`` group 1 on its stderr) reaches ``kill_at_s``; then stop robot-sim.

    The client's stderr is read here only: a second reader (``communicate``) would steal
    characters. ``close`` lists files to close afterwards.

    Returns:
        The client's stderr lines (with their terminators; a trailing partial line last) and
        ``{"at_s", "wall_s"}`` of the kill (None when not killed).
    """
    killed = {"at_s": None, "wall_s": None}
    lines: list[str] = []

    def watch() -> None:
        buf = ""
        while True:
            ch = client.stderr.read(1)
            if not ch:
                break
            buf += ch
            if ch in "\r\n":
                lines.append(buf)
                m = progress.search(buf)
                if m and kill_at_s is not None and killed["at_s"] is None:
                    if float(m.group(1)) >= kill_at_s:
                        robot_sim.send_signal(signal.SIGKILL)
                        killed["at_s"] = float(m.group(1))
                        killed["wall_s"] = time.perf_counter() - t_start
                buf = ""
        if buf:
            lines.append(buf)

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    try:
        client.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        client.kill()
        raise
    finally:
        watcher.join(timeout=5.0)
        if robot_sim.poll() is None:
            robot_sim.send_signal(signal.SIGTERM)
            try:
                robot_sim.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                robot_sim.kill()
        for f in close:
            f.close()
    return lines, killed
