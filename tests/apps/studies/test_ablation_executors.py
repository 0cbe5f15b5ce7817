"""A 2-placement ablation through the local pool and through Ray gives the same results.

Small on purpose (2 placements x right lobe x both corrections = 2 lobe scans per executor, the
normal_small phantom, a 10 mm/s sweep): what is compared is the executors, not the accuracy.
That every setting starts from the same placement is checked without scanning in
test_ablation.py.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from rsv_drake.apps.studies.ablation import AblationOptions, ablation_jobs, run_ablation
from rsv_drake.apps.studies.jobs import ResultStore, comparable, job_id
from rsv_drake.machine import code_version, cpu_tag

pytestmark = pytest.mark.slow


def _options(out: Path, executor: str) -> AblationOptions:
    return AblationOptions(
        out_dir=out,
        placements=2,
        segmenter="oracle",
        phantom="normal_small",
        settings=("both",),
        lobes=("right",),
        guidance={"speed_m_per_s": 0.01},
        executor=executor,
        workers=2,
        progress=False,
    )


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    pytest.importorskip("ray", reason="Ray is in the test extra: pip install -e '.[test]'")
    base = tmp_path_factory.mktemp("ablation")
    local = run_ablation(_options(base / "local", "local"))
    ray = run_ablation(_options(base / "ray", "ray"))
    for name, data in (("local", local), ("ray", ray)):
        assert data["run"]["job_errors"] == [], f"{name} executor: {data['run']['job_errors']}"
    return base, local, ray


def test_local_and_ray_give_the_same_results(runs):
    base, local, ray = runs
    scans, unions = ablation_jobs(_options(base / "local", "local"))
    assert len(scans) == 2 and unions == []
    a, b = ResultStore(base / "local"), ResultStore(base / "ray")
    for job in scans:
        ra, rb = a.result(job_id(job)), b.result(job_id(job))
        assert ra["status"] == "ok", ra
        assert comparable(ra) == comparable(rb)
        assert (
            a.file(job_id(job), "mask.nrrd").read_bytes()
            == b.file(job_id(job), "mask.nrrd").read_bytes()
        )
    assert local["summary"] == ray["summary"]
    assert local["run"]["executor"] == "local" and ray["run"]["executor"] == "ray"
    # each result records the machine that computed it, whichever executor ran it
    assert local["machines"] == ray["machines"] == {cpu_tag(): 2}
    assert local["code"] == ray["code"] == {code_version(): 2}


def test_placements_differ_and_volumes_near_truth(runs):
    base, local, _ = runs
    store = ResultStore(base / "local")
    scans, _ = ablation_jobs(_options(base / "local", "local"))
    by = {(j["tags"]["placement"], j["corrections"]): store.result(job_id(j)) for j in scans}
    assert by[(0, "both")]["placement_W"] != by[(1, "both")]["placement_W"]
    truth = local["ground_truth_ml"]
    for r in by.values():
        assert r["completed"]
        assert abs(r["volume_ml"] / truth - 1.0) < 0.25
        assert 0.0 <= r["dropped_ml"] < r["volume_ml"]
    s = local["summary"]["both"]
    assert s["n"] == 2 and set(s) >= {"mean_ml", "sd_ml", "mean_abs_error_percent", "n"}
    data = json.loads((base / "local" / "ablation.json").read_text())
    assert data["summary"] == local["summary"]
    assert (base / "local" / "ablation.md").read_text().count("|") > 20
    assert (base / "local" / "ablation_volumes.png").stat().st_size > 1000


def test_rerun_resumes_without_scanning(runs):
    base, local, _ = runs
    again = run_ablation(_options(base / "local", "local"))
    assert again["run"]["scans_run"] == 0 and again["run"]["scans_resumed"] == 2
    assert again["summary"] == local["summary"]
