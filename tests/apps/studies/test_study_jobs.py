"""Jobs, their ids and seeds, the resumable result store, the union job and the local pool."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rsv_drake.apps.studies.executors import LocalPoolExecutor, make_executor
from rsv_drake.apps.studies.jobs import (
    ResultStore,
    comparable,
    derive_seed,
    job_id,
    run_job,
    scan_job,
    union_job,
)
from rsv_drake.errors import RsvError
from rsv_drake.reconstruction import Grid, Volume, write_volume


def test_seeds_and_ids():
    assert derive_seed(0, "a", 1) == derive_seed(0, "a", 1)
    assert len({derive_seed(0, "a", i) for i in range(100)}) == 100
    assert derive_seed(0, "a", 1) != derive_seed(1, "a", 1)
    assert 0 <= derive_seed(7, "x") < 2**31
    j = scan_job(name="p000-right-both", side="right", corrections="both", seed=3)
    assert job_id(j) == job_id(dict(j)) and job_id(j).startswith("scan-p000-right-both-")
    assert job_id(j) != job_id({**j, "seed": 4})
    assert comparable({"a": 1, "timing": {"wall_time_s": 3}}) == {"a": 1}


def test_store_saves_atomically_and_names_a_corrupt_result(tmp_path):
    store = ResultStore(tmp_path)
    job = {"kind": "union", "name": "x"}
    assert not store.done("x") and store.result("x") is None
    store.save("x", job, {"status": "ok", "volume_ml": 1.5}, {"mask.nrrd": b"abc"})
    assert store.done("x") and store.result("x")["volume_ml"] == 1.5
    assert store.file("x", "mask.nrrd").read_bytes() == b"abc"
    assert not list(store.scans.glob(".*"))  # no temporary files left
    store.path("y").write_text("{truncated")
    with pytest.raises(RsvError, match="corrupt"):
        store.load("y")
    with pytest.raises(RsvError, match="unknown job kind"):
        run_job({"kind": "nope"})


def _mask_store(tmp_path, stray: bool = False) -> tuple[ResultStore, list[str]]:
    """Two lobe 'scans' with overlapping masks on shifted grids (frame N); ``stray``: the second
    also holds a 2-voxel body apart from its lobe."""
    store = ResultStore(tmp_path)
    ids = []
    for k, (ox, n_on) in enumerate(((0.0, 10), (3.0, 10))):
        data = np.zeros((4, 4, 20), np.uint8)
        data[:, :, :n_on] = 1  # x index 0..9: 10 voxels of 1 mm
        if stray and k == 1:
            data[0, 0, 17:19] = 1
        vol = Volume(data=data, grid=Grid((20, 4, 4), (1.0, 1.0, 1.0), (ox, 0.0, 0.0), frame="N"))
        write_volume(tmp_path / f"m{k}.nrrd", vol)
        jid = f"scan-{k}"
        store.save(
            jid,
            {"kind": "scan"},
            {"status": "ok", "volume_ml": 0.16},
            {"mask.nrrd": (tmp_path / f"m{k}.nrrd").read_bytes()},
        )
        ids.append(jid)
    return store, ids


def test_union_job_unites_lobe_masks(tmp_path):
    store, ids = _mask_store(tmp_path)
    result, files = run_job(union_job(name="u", scans=ids, directory=str(tmp_path)))
    assert files == {}
    # x in [0, 9] and [3, 12] mm: 13 columns of 4 x 4 voxels of 1 mm^3 = 0.208 ml
    assert result["volume_ml"] == pytest.approx(13 * 16 / 1000.0)
    assert result["sum_of_lobes_ml"] == pytest.approx(0.32)
    store.save("scan-1", {"kind": "scan"}, {"status": "failed", "error": "x"}, {})
    failed, _ = run_job(union_job(name="u", scans=ids, directory=str(tmp_path)))
    assert failed["status"] == "failed" and failed["volume_ml"] is None


def test_union_job_cuts_each_lobe_to_its_largest_body(tmp_path):
    store, ids = _mask_store(tmp_path, stray=True)
    cut, _ = run_job(union_job(name="u", scans=ids, directory=str(tmp_path)))
    assert cut["volume_ml"] == pytest.approx(0.208)
    assert cut["lobe_volumes_ml"] == pytest.approx([0.16, 0.16])
    assert cut["dropped_ml"] == pytest.approx([0.0, 0.002])
    raw = union_job(name="u", scans=ids, directory=str(tmp_path), keep_largest_component=False)
    assert job_id(raw) != job_id(union_job(name="u", scans=ids, directory=str(tmp_path)))
    kept, _ = run_job(raw)
    assert kept["volume_ml"] == pytest.approx(0.210)


def test_local_pool_gives_the_in_process_results(tmp_path):
    _, ids = _mask_store(tmp_path)
    jobs = [union_job(name=f"u{i}", scans=ids[: i + 1], directory=str(tmp_path)) for i in range(2)]
    seen = {}
    errors = LocalPoolExecutor(2).run(run_job, jobs, lambda j, r, f: seen.update({j["name"]: r}))
    assert errors == []
    assert {n: comparable(r) for n, r in seen.items()} == {
        j["name"]: comparable(run_job(j)[0]) for j in jobs
    }
    with pytest.raises(RsvError, match="--address"):
        make_executor("local", address="auto")
    with pytest.raises(RsvError, match="unknown executor"):
        make_executor("slurm")
    json.dumps(seen)  # results are plain JSON


def test_results_record_the_machine_and_reports_say_when_several_did(tmp_path, monkeypatch):
    from rsv_drake.apps.studies import jobs
    from rsv_drake.apps.studies.report import provenance_line
    from rsv_drake.machine import code_version, cpu_tag

    # a runner that ends early (a failed scan) still gets a wall time and the machine
    monkeypatch.setitem(jobs._RUNNERS, "scan", lambda job: ({"status": "failed"}, {}))
    result, _ = run_job({"kind": "scan"})
    assert result["timing"]["machine"] == cpu_tag() and result["timing"]["wall_time_s"] >= 0
    assert result["timing"]["code"] == code_version()
    assert result["timing"]["cpu_time_s"] >= 0  # the share of a core the job got: CPU / wall
    assert comparable(result) == {"status": "failed"}
    store = ResultStore(tmp_path)
    listed = [{"kind": "scan", "name": f"s{i}"} for i in range(5)]
    tags = ["AMD EPYC (AVX2)", "Intel Xeon (AVX-512)", "AMD EPYC (AVX2)", None]
    for job, tag in zip(listed, tags, strict=False):  # the last job has no result yet
        timing = {"wall_time_s": 1.0} | ({"machine": tag} if tag else {})
        store.save(job_id(job), job, {"status": "ok", "timing": timing}, {})
    machines = jobs.machines_of(store, listed)
    assert machines == {"AMD EPYC (AVX2)": 2, "Intel Xeon (AVX-512)": 1, "not recorded": 1}
    line = provenance_line(machines, "lobe scans")
    assert line.startswith("Lobe scans computed on: AMD EPYC (AVX2) 2; Intel Xeon (AVX-512) 1")
    assert "differ in their last bits" in line
    one = provenance_line({"AMD EPYC (AVX2)": 3, "not recorded": 2}, "lobe scans")
    assert "last bits" not in one
    assert provenance_line({}, "lobe scans") == "No lobe scans stored yet."
    mixed = provenance_line({"0.1.0+gc1c71bd": 250, "0.1.0+g2270401": 46}, "lobe scans", "code")
    assert mixed.startswith("Lobe scans computed by: 0.1.0+gc1c71bd 250; 0.1.0+g2270401 46")
    assert "mixes code versions" in mixed
    assert jobs.machines_of(store, listed, key="code") == {"not recorded": 4}


def test_time_left_spreads_each_kinds_mean_over_the_workers():
    from rsv_drake.apps.studies.runner import time_left

    done = {"scan": [60.0, 80.0], "conventional": [2.0]}
    # 4 scans at 70 s and 2 measurements at 2 s on 2 workers
    assert time_left(done, {"scan": 4, "conventional": 2}, 2, 80.0, 3) == (4 * 70 + 2 * 2) / 2
    assert time_left(done, {"scan": 0, "conventional": 0}, 2, 80.0, 3) == 0.0
    # a kind with no finished job yet, or unknown parallelism: the overall rate (80 s / 3 jobs)
    assert time_left(done, {"scan": 1, "union": 2}, 2, 80.0, 3) == pytest.approx(80.0)
    assert time_left(done, {"scan": 3}, None, 80.0, 3) == pytest.approx(80.0)
    assert time_left({}, {"scan": 2}, 2, 0.0, 0) == 0.0


def test_progress_line_uses_job_times(capsys):
    from rsv_drake.apps.studies.runner import Progress

    bar = Progress("lobe scans", ["scan"] * 5, workers=2)
    bar.update(False, "scan", 100.0)
    bar.update(True, "scan", 60.0)
    bar.close()  # in a log, the last update is written at the end
    err = capsys.readouterr().err
    assert "lobe scans: 2/5 done, 1 failed" in err
    assert err.rstrip().endswith("about 0:02:00 left")  # 3 scans x 80 s over 2 workers
    assert LocalPoolExecutor(3).parallelism == 3


def test_runs_line_adds_up_resumed_runs():
    from rsv_drake.apps.studies.report import runs_line

    runs = [
        {"ended_utc": "2026-12-17T16:36:40+00:00", "wall_time_s": 826.0, "finished": False},
        {"ended_utc": "2026-12-17T19:19:00+00:00", "wall_time_s": 9734.4, "finished": True},
    ]
    assert runs_line(runs) == (
        "The store was filled by 2 runs, 10560 s of wall time in all, 1 interrupted: "
        "2026-12-17T16:36:40+00:00 826 s (interrupted); 2026-12-17T19:19:00+00:00 9734 s."
    )


def test_a_safety_stop_is_stored_without_the_deleted_scratch_path(monkeypatch):
    from types import SimpleNamespace

    from rsv_drake.apps.scan import run as scan_run

    def stopped(scenario):
        assert scenario.recorder is None  # a study scan records nothing
        why = scan_run.Stopped(16.145, "safety_stop: probe left the workspace box", "record", 0)
        return SimpleNamespace(stopped=why)

    monkeypatch.setattr(scan_run, "run", stopped)
    job = scan_job(name="p028-left-both", side="left", corrections="both", seed=3)
    result, files = run_job(job)
    assert result["status"] == "failed" and result["volume_ml"] is None and files == {}
    assert result["error"] == (
        "scan stopped by the safety supervisor at t = 16.145 s "
        "(safety_stop: probe left the workspace box); 0 frames recorded until then"
    )
    assert "rsv-study-" not in result["error"]
