"""Ablation and study: job lists, aggregation of stored results, reports, CLI errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rsv_drake.apps.studies import ablation as ab
from rsv_drake.apps.studies import jobs as jobs_mod
from rsv_drake.apps.studies import study as st
from rsv_drake.apps.studies.jobs import ResultStore, job_id
from rsv_drake.cli import main
from rsv_drake.errors import RsvError


def test_guidance_options_reach_the_jobs_and_leave_default_ids_alone(tmp_path):
    plain, _ = ab.ablation_jobs(ab.AblationOptions(out_dir=tmp_path, placements=1))
    same, _ = ab.ablation_jobs(ab.AblationOptions(out_dir=tmp_path, placements=1, guidance={}))
    checked, _ = ab.ablation_jobs(
        ab.AblationOptions(out_dir=tmp_path, placements=1, guidance={"centering_min_response": 0.5})
    )
    assert [job_id(j) for j in plain] == [job_id(j) for j in same]  # stored results still count
    assert checked[0]["guidance"] == {"centering_min_response": 0.5}
    assert not {job_id(j) for j in plain} & {job_id(j) for j in checked}


def test_ablation_jobs_share_placements_across_settings(tmp_path):
    scans, unions = ab.ablation_jobs(ab.AblationOptions(out_dir=tmp_path))
    assert len(scans) == 296 and len(unions) == 148  # the paper's 296 scans, 148 thyroids
    assert len({job_id(j) for j in scans}) == 296
    seeds = {}
    for j in scans:
        seeds.setdefault(j["tags"]["placement"], set()).add(j["seed"])
    assert all(len(s) == 1 for s in seeds.values())  # one seed per placement: all settings
    assert len({next(iter(s)) for s in seeds.values()}) == 37
    assert {j["corrections"] for j in scans} == set(ab.SETTINGS)


def test_same_seed_same_placement_whatever_the_corrections():
    from rsv_drake.apps.studies.jobs import scan_job, scan_scenario
    from rsv_drake.scenario import load_scenario

    seed = ab.placement_seed(0, 5)
    both_lobes = load_scenario(data=f"random_seed: {seed}").initial_placements()
    for corrections in ("none", "both"):
        job = scan_job(name="p005-left", side="left", corrections=corrections, seed=seed)
        left = scan_scenario(job).initial_placements()
        assert np.allclose(both_lobes[1].GetAsMatrix4(), left[0].GetAsMatrix4())


def _fake_ablation(tmp_path, volumes, placements: int = 3, stored: int | None = None):
    """A store of the ablation's results: the given thyroid volume per setting and placement
    (None: failed), for the first ``stored`` placements (default all)."""
    opts = ab.AblationOptions(
        out_dir=tmp_path, placements=placements, segmenter="oracle", phantom="cirs074"
    )
    scans, unions = ab.ablation_jobs(opts)
    store = ResultStore(tmp_path)
    stored = placements if stored is None else stored
    for j in scans:
        if j["tags"]["placement"] >= stored:
            continue
        store.save(
            job_id(j),
            j,
            {"status": "ok", "volume_ml": 15.0, "completed": True, "timing": {"wall_time_s": 30.0}},
            {},
        )
    for u in unions:
        if u["tags"]["placement"] >= stored:
            continue
        v = volumes[u["tags"]["corrections"]][u["tags"]["placement"]]
        store.save(job_id(u), u, {"status": "ok" if v else "failed", "volume_ml": v}, {})
    return opts, scans, unions


def test_ablation_summary_report_and_findings(tmp_path):
    vols = {
        "none": [26.0, 30.0, 34.0],
        "shadow": [29.0, 31.0, 33.0],
        "centering": [24.0, 30.0, 36.0],
        "both": [29.5, 30.0, None],
    }
    opts, scans, unions = _fake_ablation(tmp_path, vols)
    data = ab.collect(opts, scans, unions)
    s = data["summary"]
    assert s["none"]["mean_ml"] == pytest.approx(30.0) and s["none"]["sd_ml"] == pytest.approx(4)
    assert s["both"]["n"] == 2 and s["both"]["n_failed"] == 1
    truth = data["ground_truth_ml"]
    assert s["shadow"]["mean_abs_error_percent"] == pytest.approx(
        np.mean([abs(v / truth - 1) * 100 for v in vols["shadow"]])
    )
    # three placements: the SDs are ordered as in the paper, but nothing is shown by them
    f = data["findings"]
    assert {v["verdict"] for v in f.values()} == {"not shown"}
    assert all("test not run: too few" in v["why"] for v in f.values())
    tests = {c["id"]: c for c in data["tests"]["comparisons"]}
    assert tests["abs_error:none-both"]["test"]["n"] == [2]
    assert tests["sd:shadow/both"]["effect"]["not_computed"].startswith("too few placements")
    assert data["scans_to_review"]["scans"] == []  # every fake lobe scan completed, nothing cut
    paths = ab.write_outputs(data, tmp_path, "html")
    html = paths["report"].read_text()
    assert "29.30" in html and "3.63" in html and "<table>" in html  # the paper's Table I
    assert "Lobe scans to look at" not in html
    assert json.loads(paths["json"].read_text())["summary"]["none"]["n"] == 3
    assert len(paths["csv"].read_text().splitlines()) == 1 + 12
    assert paths["volumes_png"].stat().st_size > 1000


def test_study_jobs_and_improvement(tmp_path):
    opts = st.StudyOptions(out_dir=tmp_path, segmenter="oracle")
    jobs, unions = st.study_jobs(opts, "cirs074")
    conv = [j for j in jobs if j["kind"] == "conventional"]
    scans = [j for j in jobs if j["kind"] == "scan"]
    assert len(conv) == 72 and len(scans) == 72 and len(unions) == 36  # 12 x 3 x 2 lobes
    pairs = {}
    for j in scans:
        pairs.setdefault((j["tags"]["operator"], j["tags"]["repetition"]), set()).add(j["seed"])
    assert all(len(s) == 1 for s in pairs.values()) and len(pairs) == 36
    assert scans[0]["operator"]["offset_sd_mm"] < scans[-1]["operator"]["offset_sd_mm"]
    store = ResultStore(tmp_path)
    for j in conv:  # experts 12 + 12 = 24 ml, non-experts 9 + 9 = 18 ml
        v = 12.0 if j["tags"]["group"] == "experts" else 9.0
        store.save(
            job_id(j),
            j,
            {
                "status": "ok",
                "volume_ml": v,
                "length_mm": 50.0,
                "width_mm": 25.0,
                "depth_mm": 20.0,
                "length_truncated": True,
            },
            {},
        )
    for u in unions:
        store.save(
            job_id(u), u, {"status": "ok", "volume_ml": 31.0, "lobe_volumes_ml": [15.5, 15.5]}, {}
        )
    data = st.collect(opts, jobs, unions, 30.0, "cirs074")
    s = data["summary"]
    assert s["experts"]["conventional"]["mean_ml"] == pytest.approx(24.0)
    assert s["non_experts"]["robotic"]["n"] == 21
    assert data["improvement_percent"]["experts"] == pytest.approx(100 * (20 - 10 / 3) / 20)
    assert data["expert_gap_ml"]["conventional"] == pytest.approx(6.0)
    # every measurement the same within a group and method: every test is degenerate, every
    # finding not shown, however large the differences
    f = data["findings"]
    assert {v["verdict"] for v in f.values()} == {"not shown"}
    assert "degenerate" in f["robot_beats_conventional_experts"]["why"]
    assert "degenerate" in f["robot_smaller_sd_non_experts"]["why"]
    paths = st.write_outputs(data, tmp_path)
    md = paths["report"].read_text()
    assert "23.75 +/- 4.83" in md and "24.00 +/- 0.00" in md and "caliper_bias_mm" in md


def test_two_placements_run_no_test_and_show_no_finding(tmp_path):
    # the issue's `rsv ablation --placements 2`: two values per setting made Brown-Forsythe
    # print p = 1.26e-57 and the findings say "yes"
    vols = {
        "none": [31.93, 28.41],
        "shadow": [30.22, 30.30],
        "centering": [29.10, 33.70],
        "both": [30.01, 30.20],
    }
    opts, scans, unions = _fake_ablation(tmp_path, vols, placements=2)
    data = ab.collect(opts, scans, unions)
    tests = data["tests"]
    assert tests["family_size"] == 0 and tests["family_planned"] == 10
    for c in tests["comparisons"]:
        assert c["test"]["p"] is None and c["p_holm"] is None and c["test"]["not_run"]
        if c["kind"] != "abs_error":
            assert "degenerate" in c["test"]["not_run"]  # two values: no spread of |x - median|
    assert {f["verdict"] for f in data["findings"].values()} == {"not shown"}
    assert len(data["findings"]) == 5
    md = ab.write_outputs(data, tmp_path)["report"].read_text()
    assert "| not shown |" in md and "| yes |" not in md and "| 0.00 |" not in md
    # the paper's figures stay beside ours
    assert "SD shadow 1.69 vs both 1.00 ml (ratio 1.69)" in md
    # power from this pilot of two placements, and at the paper's effect
    p = data["power"]
    assert p["n_pilot"] == 2 and p["family_size"] == 10 and p["alpha"] == pytest.approx(0.005)
    rows = {r["id"]: r for r in p["rows"]}
    from rsv_drake.apps.studies import power as pw

    assert rows["sd:shadow/both"]["paper_effect"] == pytest.approx(1.69)
    assert rows["sd:shadow/both"]["n_paper_f"] == pw.n_for_sd_ratio(1.69, 0.005)
    ours = np.std(vols["centering"], ddof=1) / np.std(vols["none"], ddof=1)
    assert rows["sd:centering/none"]["pilot_effect"] == pytest.approx(ours)
    assert "Power: placements needed" in md


def test_enough_placements_show_what_the_data_show(tmp_path):
    # 16 placements with the paper's SDs (shadow and both tight, none and centering wide): the
    # tight-vs-wide findings hold; centering vs none (same SD here) is not shown
    rng = np.random.default_rng(0)
    n = 16
    base = rng.standard_normal(n)
    other = rng.standard_normal(n)
    vols = {
        "none": list(30 + 4.0 * base),
        "shadow": list(30 + 0.5 * rng.standard_normal(n)),
        "centering": list(30 + 4.0 * other),
        "both": list(30 + 0.1 * rng.standard_normal(n)),
    }
    opts, scans, unions = _fake_ablation(tmp_path, vols, placements=n)
    data = ab.collect(opts, scans, unions)
    f = data["findings"]
    assert f["both_lowest_sd"]["verdict"] == "holds"
    assert f["shadow_better_than_none_sd"]["verdict"] == "holds"
    assert f["both_better_than_shadow_sd"]["verdict"] == "holds"
    assert f["centering_worse_than_none_sd"]["verdict"] == "not shown"
    tests = data["tests"]
    assert tests["family_size"] == 10
    c = {c["id"]: c for c in tests["comparisons"]}["sd:shadow/both"]
    assert c["p_holm"] >= c["test"]["p"] and c["effect"]["low"] > 1
    # reproducible: the bootstrap seeds come from --seed and the comparison
    again = ab.collect(opts, scans, unions)
    assert again["tests"] == tests


def test_report_only_rebuilds_from_the_store_and_plan_reads_the_pilot(tmp_path, capsys):
    vols = {s: [30.0 + i + k for i in range(4)] for k, s in enumerate(ab.SETTINGS)}
    _fake_ablation(tmp_path, vols, placements=4, stored=2)
    common = ["--segmenter", "oracle", "--phantom", "cirs074", "--out", str(tmp_path)]
    assert main(["ablation", "--placements", "4", "--report-only", *common]) == 0
    out = capsys.readouterr().out
    assert "nothing run" in out and not (tmp_path / "runs.jsonl").exists()
    data = json.loads((tmp_path / "ablation.json").read_text())
    assert data["summary"]["none"]["n_missing"] == 2 and data["summary"]["none"]["n_failed"] == 0
    assert "Not every result is in the store yet" in (tmp_path / "ablation.md").read_text()
    # --plan: the two stored placements are the pilot; nothing is written
    (tmp_path / "ablation.md").unlink()
    assert main(["ablation", "--plan", *common]) == 0
    out = capsys.readouterr().out
    assert "the 2 placements of this store" in out and "| both_lowest_sd |" in out
    assert not (tmp_path / "ablation.md").exists()
    # no pilot yet: the paper's effects, and what the pilot needs
    empty = tmp_path / "empty"
    assert main(["ablation", "--plan", "--segmenter", "oracle", "--out", str(empty)]) == 0
    out = capsys.readouterr().out
    assert "holds 0 complete placements" in out and "rsv ablation --placements 10" in out
    assert not empty.exists()
    # a store without this run's results, and --plan with --report-only: one line, exit 2
    assert main(["ablation", "--report-only", "--segmenter", "oracle", "--out", str(empty)]) == 2
    assert "no results of this study in" in capsys.readouterr().err
    assert main(["study", "--report-only", "--out", str(empty)]) == 2
    assert "no results of this study in" in capsys.readouterr().err
    assert main(["ablation", "--plan", "--report-only", *common]) == 2
    assert "exclude each other" in capsys.readouterr().err


def test_study_findings_hold_on_a_clear_simulated_difference(tmp_path):
    opts = st.StudyOptions(out_dir=tmp_path, segmenter="oracle")
    jobs, unions = st.study_jobs(opts, "cirs074")
    store = ResultStore(tmp_path)
    rng = np.random.default_rng(0)
    for j in jobs:
        if j["kind"] == "conventional":  # experts 2 x 12 ml, non-experts 2 x 9 ml, wide
            mean = 12.0 if j["tags"]["group"] == "experts" else 9.0
            r = {"status": "ok", "volume_ml": rng.normal(mean, 1.5), "length_truncated": False}
            r |= {"length_mm": 50.0, "width_mm": 25.0, "depth_mm": 20.0}
            store.save(job_id(j), j, r, {})
    for u in unions:  # robotic: 31 ml, tight, the same for both groups
        v = rng.normal(31.0, 0.4)
        store.save(
            job_id(u), u, {"status": "ok", "volume_ml": v, "lobe_volumes_ml": [v / 2] * 2}, {}
        )
    data = st.collect(opts, jobs, unions, 30.0, "cirs074")
    f = data["findings"]
    assert {v["verdict"] for v in f.values()} == {"holds"}, f
    tests = data["tests"]
    assert tests["family_size"] == tests["family_planned"] == 7
    gap = {c["id"]: c for c in tests["comparisons"]}["gap_reduction"]
    assert gap["effect"]["n"] == [5, 7] and gap["effect"]["low"] > 0  # operators resampled
    md = st.write_outputs(data, tmp_path)["report"].read_text()
    assert "| holds |" in md and "gap 5.19 ml conventional, 1.00 ml robotic" in md


def test_cli_errors_are_one_line(capsys, tmp_path):
    assert main(["ablation", "--placements", "0", "--out", str(tmp_path / "a")]) == 2
    assert "--placements must be at least 1" in capsys.readouterr().err
    assert main(["study", "--repetitions", "0", "--out", str(tmp_path / "s")]) == 2
    missing = str(tmp_path / "none.safetensors")
    assert main(["ablation", "--weights", missing, "--out", str(tmp_path / "b")]) == 2
    assert "weights not found" in capsys.readouterr().err
    bad = ["--centering-min-response", "1.5", "--out", str(tmp_path / "c")]
    assert main(["study", *bad]) == 2 and main(["scan", *bad]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all("LobeCentering.min_response must lie in (0, 1]" in e for e in err)
    assert not (tmp_path / "c").exists()  # refused before anything ran or was written
    import argparse

    from rsv_drake.apps.studies.cli import register
    from rsv_drake.guidance.arguments import guidance_overrides

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["ablation", "--centering-largest-body"])
    assert guidance_overrides(args) == {"centering_largest_body": True}
    assert guidance_overrides(parser.parse_args(["ablation"])) == {}  # the paper's rule
    with pytest.raises(RsvError):
        ab.check_weights("magic", None)


def test_bad_out_phantom_or_ray_address_is_one_line_before_any_job(capsys, tmp_path):
    import socket

    from rsv_drake.apps.studies.ray_cluster import check_reachable

    a_file = tmp_path / "results.txt"
    a_file.write_text("the user's data\n")
    for command in ("ablation", "study"):
        assert main([command, "--segmenter", "oracle", "--out", str(a_file)]) == 2
        assert "is a file, not a directory" in capsys.readouterr().err
    assert a_file.read_text() == "the user's data\n"  # neither read nor overwritten
    blocked = a_file / "sub"  # below a file: cannot be made
    assert main(["ablation", "--segmenter", "oracle", "--out", str(blocked)]) == 2
    assert "cannot create the output directory" in capsys.readouterr().err
    # an unknown phantom stops the run before any scan stores a failed result
    for command in ("ablation", "study"):
        out = tmp_path / f"{command}-nosuch"
        args = [command, "--segmenter", "oracle", "--phantom", "nosuch", "--out", str(out)]
        assert main(args) == 2
        assert "unknown phantom 'nosuch'" in capsys.readouterr().err
        assert not out.exists()
    # a Ray address that does not answer: one line at once, not Ray's minutes of retries
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        free_port = s.getsockname()[1]
    with pytest.raises(RsvError, match="cannot reach the Ray cluster at '127.0.0.1:"):
        check_reachable(f"127.0.0.1:{free_port}")
    with pytest.raises(RsvError, match="not a Ray address"):
        check_reachable("garbage")
    with socket.socket() as listening:
        listening.bind(("127.0.0.1", 0))
        listening.listen()
        port = listening.getsockname()[1]
        check_reachable(f"127.0.0.1:{port}")
        check_reachable(f"ray://127.0.0.1:{port}")


@pytest.mark.slow
def test_conventional_study_end_to_end(tmp_path, capsys):
    opts = st.StudyOptions(
        out_dir=tmp_path,
        group_sizes={"experts": 1, "non_experts": 1},
        repetitions=2,
        methods=("conventional",),
        workers=1,
        progress=False,
    )
    data = st.run_study(opts)
    s = data["summary"]
    assert s["experts"]["conventional"]["n"] == 2 and s["non_experts"]["conventional"]["n"] == 2
    assert (
        s["experts"]["conventional"]["mean_abs_error_percent"]
        < s["non_experts"]["conventional"]["mean_abs_error_percent"]
    )
    assert len(list((tmp_path / "scans").glob("conventional-*.json"))) == 8
    assert data["run"]["machine"]["usable_cpus"] >= 1  # what the wall time was measured on
    report = (tmp_path / f"study.{opts.report_format}").read_text()
    assert f"Executor local (on {data['run']['machine']['cpu']}" in report
    # the same study through the command line resumes every job and says where it ran
    args = ["study", "--experts", "1", "--non-experts", "1", "--repetitions", "2"]
    args += ["--methods", "conventional", "--workers", "1", "--no-progress"]
    assert main(args + ["--out", str(tmp_path), "--json", str(tmp_path / "again.json")]) == 0
    again = json.loads((tmp_path / "again.json").read_text())
    assert again["run"]["jobs_run"] == 0 and again["summary"] == data["summary"]
    assert f"machine: {data['run']['machine']['cpu']}" in capsys.readouterr().out
    runs = ResultStore(tmp_path).runs()  # both runs logged: the first ran all 8, the resume none
    assert [(r["jobs_run"], r["finished"]) for r in runs] == [(8, True), (0, True)]
    report = (tmp_path / f"study.{opts.report_format}").read_text()
    assert "The store was filled by 2 runs" in report


def test_an_interrupted_run_is_logged_and_a_cut_line_skipped(tmp_path, monkeypatch):
    from rsv_drake.apps.studies import runner

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(runner, "run_jobs", interrupted)
    opts = ab.AblationOptions(out_dir=tmp_path, placements=1, workers=1, progress=False)
    scans, unions = ab.ablation_jobs(opts)
    with pytest.raises(KeyboardInterrupt):
        ab.execute(opts, scans, unions, label="scans", noun="scans")
    store = ResultStore(tmp_path)
    with open(store.runs_path, "a") as fh:
        fh.write('{"ended_utc": "2026-12-17T19:2')  # a line a crash cut short
    (run,) = store.runs()
    assert run["finished"] is False and run["scans_run"] == 0 and run["code"]


def test_run_line_names_the_machine_and_who_it_was_for_ray():
    from rsv_drake.apps.studies.report import run_line

    machine = {"cpu": "AMD EPYC", "vector_isa": "avx2", "usable_cpus": 2, "python": "3.11.7"}
    local = {"executor": "local", "wall_time_s": 3474.2, "machine": machine}
    assert run_line(local, "296 scans run") == (
        "Executor local (on AMD EPYC (AVX2), 2 CPUs, Python 3.11.7); wall time 3474 s; "
        "296 scans run."
    )
    assert "(driver on AMD EPYC" in run_line(local | {"executor": "ray"}, "n")
    cluster = {"address": "10.0.0.1:6379", "nodes": 4, "cpus": 128, "authentication": "token"}
    assert run_line(local | {"executor": "ray", "cluster": cluster}, "n").startswith(
        "Executor ray at 10.0.0.1:6379, 4 nodes, 128 CPUs, token authentication (driver on AMD"
    )
    one = {"address": "h:1", "nodes": 1, "cpus": 1, "authentication": "disabled"}
    assert "at h:1, 1 node, 1 CPU, no authentication" in run_line(
        local | {"executor": "ray", "cluster": one}, "n"
    )
    # a run entry from before machines were recorded still reports
    assert run_line({"executor": "local", "wall_time_s": 5.0}, "n") == (
        "Executor local; wall time 5 s; n."
    )


def test_scans_to_review_lists_failures_then_the_largest_cuts(tmp_path):
    opts = ab.AblationOptions(out_dir=tmp_path, placements=2, segmenter="quicknat")
    scans, unions = ab.ablation_jobs(opts)
    store = ResultStore(tmp_path)
    ok = {"status": "ok", "volume_ml": 15.0, "completed": True}
    special = {
        "p001-left-both": {"status": "failed", "volume_ml": None, "error": "safety_stop: box"},
        "p000-right-none": ok | {"completed": False, "dropped_ml": 0.0},
        "p000-left-none": ok | {"dropped_ml": 5.1},
        "p001-left-none": ok | {"dropped_ml": 0.2},
        "p001-right-none": ok | {"dropped_ml": 0.3},
    }
    for j in scans:
        if j["name"] == "p001-right-both":
            continue  # no result yet: not listed, not counted
        store.save(job_id(j), j, special.get(j["name"], ok | {"dropped_ml": 0.0}), {})
    review = jobs_mod.scans_to_review(store, scans, largest_cuts=2)
    assert [e["scan"] for e in review["scans"]] == [
        "p000-right-none",
        "p001-left-both",
        "p000-left-none",
        "p001-right-none",
    ]
    assert review["scans"][1]["error"] == "safety_stop: box"
    assert review["n_scans"] == len(scans) - 1 and review["n_cut"] == 3
    assert review["median_cut_ml"] == 0.3 and review["max_cut_ml"] == 5.1
    data = ab.collect(opts, scans, unions)
    md = ab.write_outputs(data, tmp_path)["report"].read_text()
    assert "## Lobe scans to look at" in md and "safety_stop: box" in md
    assert "2 of 15 lobe scans failed or did not complete" in md
    assert "3 had detached bodies cut off" in md and "(median 0.30 ml, largest 5.10 ml)" in md
