"""Two processes over UDP multicast inside a private network namespace (DESIGN.md): ``rsv
robot-sim`` and ``rsv hardware-contact`` settle the contact; killing robot-sim mid-run trips the
stale-status rules within 20 ms of their limits and the recording made until then loads.

These run at real time on a shared machine: they assert what must hold under CPU contention
(settling, trip latencies on the client's clock, intact files), not timing of the machine."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rsv_drake.apps.two_process import in_namespace_command
from rsv_drake.recording.sweep_log import read_sweep_log

ROOT = Path(__file__).resolve().parents[2]


def _namespace_works() -> str | None:
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return "unshare or ip is not installed"
    r = subprocess.run(in_namespace_command("true"), capture_output=True, text=True)
    return None if r.returncode == 0 else f"unshare -n failed: {r.stderr.strip()[:120]}"


REASON = _namespace_works()
pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(REASON is not None, reason=f"needs a private network namespace: {REASON}"),
]


def run_in_namespace(out: Path, *args: str) -> dict:
    script = ROOT / "tests" / "fixtures" / "hardware_two_process.py"
    cmd = f"{sys.executable} {script} {out} --no-in-process {' '.join(args)}"
    r = subprocess.run(
        in_namespace_command(cmd),
        capture_output=True,
        text=True,
        timeout=150,
        cwd=ROOT,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
    )
    assert r.returncode == 0, r.stdout[-800:] + r.stderr[-1500:]
    return json.loads((out / "summary.json").read_text())


def test_two_processes_settle_the_contact(tmp_path):
    s = run_in_namespace(tmp_path / "run", "--settle", "1.5", "--hold", "1.0", "--image-rate", "10")
    f = s["client"]["force_measured_n"]
    assert abs(f["mean"] - 5.0) < 0.15 and f["rms_error"] < 0.5
    assert s["client"]["torque_max_fraction_of_limit"] <= 0.8 + 1e-9
    assert s["client"]["joint_min_margin_rad"] > 0.035
    assert all(
        e["kind"] in ("safety_hold", "safety_clear", "safety_pause")
        for e in s["client"]["safety_events"]
    )  # at most late status on a busy machine
    assert s["recording"]["frames"] > 0 and s["recording"]["frames_monotonic"]


def test_killing_robot_sim_trips_stale_status_and_keeps_the_recording(tmp_path):
    out = tmp_path / "kill"
    s = run_in_namespace(
        out, "--settle", "1.0", "--hold", "4.0", "--kill-at", "1.5", "--image-rate", "10"
    )
    c = s["client"]
    assert s["killed"]["at_client_s"] is not None
    st = c["stale_status"]
    assert -1e-9 <= st["stop_trip_latency_s"] <= 0.02  # at the limit or after it
    assert st["hold_trip_latency_s"] is not None and -1e-9 <= st["hold_trip_latency_s"] <= 0.02
    assert c["stopped_at_s"] < 5.0  # the run ended on the stop, not its duration
    log = read_sweep_log(out / "recording")
    assert log.ignored_bytes == {"frames": 0, "poses": 0, "events": 0}
    assert log.pose_times.max() >= c["stopped_at_s"]
    assert np.all(np.diff(log.frame_times) > 0)
    assert any(e["kind"] == "safety_stop" for e in log.events)
