"""Fixtures of the notebook and page-rendering tests: one quick scan shared by the session
(notebook 4 reads it; its report page and Meshcat replay are rendered) and headless Chromium."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def quick_scan(tmp_path_factory) -> tuple[Path, dict]:
    """A one-lobe oracle scan with the quick guidance, its report page and Meshcat replay."""
    from pydrake.geometry import Meshcat

    from rsv_drake.apps.scan.outputs import write_scan
    from rsv_drake.apps.scan.replay import Replay
    from rsv_drake.apps.scan.run import run
    from rsv_drake.apps.scan.stepper import quick_guidance
    from rsv_drake.scenario import load_scenario

    out = tmp_path_factory.mktemp("quick_scan") / "scan"
    scenario = load_scenario(
        scenario_name="OracleScan",
        data=f"""
random_seed: 3
scan: {{lobes: [right], max_sim_time_s: 40.0}}
compounder: {{spacing_mm: 0.5}}
recorder: {{directory: '{out}/recording'}}
""",
    )
    scenario.guidance = quick_guidance()
    meshcat, replay = Meshcat(), Replay(out / "replay.html")
    result = run(scenario, meshcat=meshcat, on_built=lambda scan, ctx: replay.start(meshcat))
    html = replay.finish(meshcat, result)
    report = write_scan(result, out, extra={"meshcat_html": str(html)})
    return out, report


def _install_chromium() -> str | None:
    """Install Debian's chromium when absent (root with apt-get only); None, or why not."""
    if shutil.which("chromium"):
        return None
    if shutil.which("apt-get") is None:
        return "chromium is not installed and there is no apt-get to install it"
    if os.geteuid() != 0:
        return "chromium is not installed and installing it needs root (apt-get install chromium)"
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    for cmd in (["apt-get", "update", "-q"], ["apt-get", "install", "-y", "-q", "chromium"]):
        r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=900)
        if r.returncode != 0:
            return f"{' '.join(cmd)} failed: {r.stderr.strip()[-200:]}"
    return None if shutil.which("chromium") else "apt-get installed no chromium binary"


@pytest.fixture(scope="session")
def chromium() -> str:
    """Path of a headless-capable chromium (installed by the fixture when absent and possible)."""
    why = _install_chromium()
    if why is not None:
        pytest.skip(why)
    return shutil.which("chromium")
