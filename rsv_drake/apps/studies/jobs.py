"""Study jobs: one lobe scan, one conventional lobe measurement, or one thyroid union.

A job is a plain JSON-able dict with a ``kind`` (``scan``, ``conventional``, ``union``); its id
(:func:`job_id`) is a readable prefix plus a hash of the whole dict, so a job whose parameters
change gets a new id and never reuses a stale result. :func:`run_job` runs one job anywhere (a
pool worker, a Ray task) and returns ``(result, files)``: the result dict and the files to keep
(name -> bytes; a scan's compounded lobe mask), so a remote worker needs no shared filesystem.
:class:`ResultStore` keeps them under ``DIR/scans/`` (``<job-id>.json`` written atomically, last),
which is what lets an interrupted run resume: a job whose JSON exists is done.

Results hold no wall-clock figures outside ``timing``, so the same job gives the same result
dict, whichever executor runs it (:func:`comparable`).

Job kinds:

- ``scan``: :func:`rsv_drake.apps.scan.run.run` of one lobe in memory (:func:`scan_scenario`)
  with the operator placement drawn from ``seed`` (both lobes' placements come from the same
  seed, so a placement index gives the same pair of poses for every correction setting), no
  recording and no B-mode volumes; the lobe's compounded mask (NRRD, frame N) comes back as a
  file. A scan the system itself ends (a safety stop, no lobe found:
  :class:`~rsv_drake.errors.RsvError`) is a result with ``status`` ``failed``, kept like
  any other (rerunning would give the same).
- ``conventional``: :func:`rsv_drake.apps.studies.conventional.measure_lobe` of one lobe.
- ``union``: the thyroid volume of two scan jobs' lobe masks united in one grid (the paper:
  "all scans and segmentation masks were compounded and the volume was calculated per thyroid").
"""

from __future__ import annotations

import hashlib
import json
import math
import tempfile
from pathlib import Path

import numpy as np

from rsv_drake.atomic_files import write_bytes_atomic, write_text_atomic
from rsv_drake.errors import RsvError


def derive_seed(*parts) -> int:
    """A deterministic 31-bit seed from a base seed and labels (ints or strings)."""
    key = [
        p if isinstance(p, int) else int.from_bytes(hashlib.sha256(str(p).encode()).digest()[:4])
        for p in parts
    ]
    return int(np.random.SeedSequence(key).generate_state(1)[0] & 0x7FFFFFFF)


def job_id(job: dict) -> str:
    """Readable, parameter-hashed id of a job (file-name safe)."""
    digest = hashlib.sha256(json.dumps(job, sort_keys=True).encode()).hexdigest()[:10]
    return f"{job['kind']}-{job.get('name', 'job')}-{digest}"


def comparable(result: dict) -> dict:
    """A result without its wall-clock figures (for comparing executors and reruns)."""
    return {k: v for k, v in result.items() if k != "timing"}


# -- scan ---------------------------------------------------------------------------------------


def scan_job(
    *,
    name: str,
    side: str,
    corrections: str,
    seed: int,
    segmenter: str = "oracle",
    phantom: str | None = None,
    operator: dict | None = None,
    guidance: dict | None = None,
    max_sim_time_s: float = 240.0,
    spacing_mm: float = 0.3,
    weights: str | None = None,
    tags: dict | None = None,
) -> dict:
    """A lobe-scan job (see the module docstring). ``operator`` and ``guidance`` override fields
    of :class:`~rsv_drake.guidance.placement.OperatorModel` and
    :class:`~rsv_drake.guidance.scan_logic.GuidanceParams`."""
    return {
        "kind": "scan",
        "name": name,
        "side": side,
        "corrections": corrections,
        "seed": int(seed),
        "segmenter": segmenter,
        "phantom": phantom,
        "operator": dict(operator or {}),
        "guidance": dict(guidance or {}),
        "max_sim_time_s": float(max_sim_time_s),
        "spacing_mm": float(spacing_mm),
        "weights": weights,
        "tags": dict(tags or {}),
    }


def scan_scenario(job: dict, *, recording_dir: str | None = None):
    """The scenario of a lobe-scan job: the packaged default with the job's phantom, seed,
    segmenter, correction setting and overrides, one lobe, no figures' worth of outputs (masks
    only; an oracle scan synthesizes only the image columns its rules read) and, without
    ``recording_dir``, no recording."""
    from rsv_drake.guidance.arguments import apply_guidance_overrides
    from rsv_drake.guidance.placement import OperatorModel
    from rsv_drake.guidance.rules import correction_setting
    from rsv_drake.recording.recorder import RecorderConfig
    from rsv_drake.scenario import Oracle, QuickNat, SimUltrasound, load_scenario

    scenario = load_scenario()
    if job["phantom"]:
        scenario.phantom = job["phantom"]
    scenario.random_seed = int(job["seed"])
    oracle = job["segmenter"] == "oracle"
    scenario.segmenter = Oracle() if oracle else QuickNat(weights=job["weights"] or "")
    scenario.corrections = correction_setting(job["corrections"])
    apply_guidance_overrides(scenario.guidance, scenario.corrections, job["guidance"])
    scenario.scan.lobes = [job["side"]]
    scenario.scan.operator = OperatorModel(**job["operator"])
    scenario.scan.max_sim_time_s = float(job["max_sim_time_s"])
    scenario.compounder.spacing_mm = float(job["spacing_mm"])
    scenario.compounder.bmode = False
    if recording_dir is None:
        scenario.recorder = None
    else:  # a scratch recording, deleted after the job and rerun if the job is lost: no fsyncs
        scenario.recorder = RecorderConfig(directory=recording_dir, sync_period_s=math.inf)
    # an oracle scan reads the image only where its rules look: the same frames there, bit for
    # bit, and no others
    columns = "consumed" if oracle and scenario.recorder is None else "all"  # (recording: all)
    scenario.ultrasound = SimUltrasound(image_columns=columns)
    scenario.validate()
    return scenario


def _run_scan_job(job: dict) -> tuple[dict, dict]:
    from rsv_drake.apps.scan.run import run

    base = {"status": "ok", "side": job["side"], "corrections": job["corrections"]}
    scenario = scan_scenario(job)
    try:
        result = run(scenario)
    except RsvError as exc:
        if "weights" in str(exc).lower() and job["segmenter"] == "quicknat":
            raise  # a setup problem of the whole study, not an outcome of this scan
        return {**base, "status": "failed", "error": str(exc), "volume_ml": None}, {}
    if result.stopped is not None:
        return {
            **base,
            "status": "failed",
            "error": result.stopped.summary(),
            "volume_ml": None,
        }, {}
    lobe = result.lobes[0]
    kinds: dict[str, int] = {}
    for e in result.events:
        kinds[e.kind] = kinds.get(e.kind, 0) + 1
    out = {
        **base,
        "volume_ml": float(lobe.volume_ml),
        # left out of the lobe by the largest-body cut (compounder.keep_largest_component)
        "dropped_ml": float(lobe.dropped_ml),
        "ground_truth_ml": float(result.ground_truth_ml),
        "error_percent": float(result.error_percent),
        "completed": bool(result.completed),
        "frames": int(lobe.frames),
        "dropped_frames": lobe.dropped_frames,
        # the sweep's largest gap between frames and what the compounding bridged (mm)
        "largest_frame_gap_mm": lobe.largest_gap_mm,
        "gap_bridged_mm": lobe.fill_reach_mm,
        "ends_found": list(result.ends_found),
        "event_counts": kinds,
        "placement_W": np.asarray(result.placements_W[0]).tolist(),
        "force_n": result.force_n,
        "sim_time_s": float(result.sim_time_s),
        "timing": {"wall_time_s": float(result.wall_time_s)},
    }
    return out, {"mask.nrrd": _volume_bytes(result.volumes.masks[0])}


def _volume_bytes(volume) -> bytes:
    """The NRRD file of a volume, as bytes (kept in the store; opens in 3D Slicer)."""
    from rsv_drake.reconstruction import write_volume

    with tempfile.TemporaryDirectory(prefix="rsv-mask-") as tmp:
        path = Path(tmp) / "mask.nrrd"
        write_volume(path, volume)
        return path.read_bytes()


# -- conventional ---------------------------------------------------------------------------------


def conventional_job(
    *,
    name: str,
    side: str,
    behaviour: dict,
    seed: int,
    personal_bias_mm: float,
    phantom: str = "cirs074",
    tags: dict | None = None,
) -> dict:
    """A conventional 2D measurement of one lobe by one operator (one repetition)."""
    return {
        "kind": "conventional",
        "name": name,
        "side": side,
        "behaviour": dict(behaviour),
        "seed": int(seed),
        "personal_bias_mm": float(personal_bias_mm),
        "phantom": phantom,
        "tags": dict(tags or {}),
    }


def _run_conventional_job(job: dict) -> tuple[dict, dict]:
    import time

    from rsv_drake.apps.studies.conventional import measure_lobe
    from rsv_drake.apps.studies.operators import ConventionalBehaviour
    from rsv_drake.imaging.phantom_imager import PhantomImager
    from rsv_drake.phantom import load_phantom

    t0 = time.monotonic()
    phantom = load_phantom(job["phantom"])
    imager = PhantomImager.make(phantom, seed=job["seed"] & 0xFFFF)
    rng = np.random.default_rng(job["seed"])
    m = measure_lobe(
        imager,
        job["side"],
        ConventionalBehaviour(**job["behaviour"]),
        rng,
        personal_bias_mm=job["personal_bias_mm"],
    )
    truth = phantom.ground_truth()["lobes_ml"][job["side"]]
    result = {
        "status": "ok",
        "side": job["side"],
        **m,
        "ground_truth_ml": float(truth),
        "timing": {"wall_time_s": time.monotonic() - t0},
    }
    return result, {}


# -- union --------------------------------------------------------------------------------------


def union_job(
    *,
    name: str,
    scans: list[str],
    directory: str,
    keep_largest_component: bool = True,
    tags: dict | None = None,
) -> dict:
    """The thyroid volume of the lobe masks of the scan jobs ``scans`` (ids) in ``directory``.

    ``keep_largest_component``: each stored lobe mask is cut to its largest connected body first
    (:func:`~rsv_drake.reconstruction.largest_component`), as a scan does; stored masks from
    before that step get it here.
    """
    return {
        "kind": "union",
        "name": name,
        "scans": list(scans),
        "directory": str(directory),
        "keep_largest_component": bool(keep_largest_component),
        "tags": dict(tags or {}),
    }


def _run_union_job(job: dict) -> tuple[dict, dict]:
    from rsv_drake.reconstruction import (
        largest_component,
        read_volume,
        union_volumes,
        voxel_volume_ml,
    )

    store = ResultStore(job["directory"])
    results = [store.result(s) for s in job["scans"]]
    if any(r is None for r in results):
        raise RsvError(f"union {job['name']}: a lobe scan has no result yet; run the scans first")
    failed = [s for s, r in zip(job["scans"], results, strict=True) if r["status"] != "ok"]
    if failed:
        return {"status": "failed", "error": f"lobe scans failed: {failed}", "volume_ml": None}, {}
    vols = [read_volume(store.file(s, "mask.nrrd"), frame="N") for s in job["scans"]]
    dropped = [0.0] * len(vols)
    if job.get("keep_largest_component", False):
        cut = [largest_component(v) for v in vols]
        vols, dropped = [v for v, _ in cut], [d for _, d in cut]
    union = union_volumes(vols)
    lobes = [voxel_volume_ml(v) for v in vols]
    return {
        "status": "ok",
        "volume_ml": voxel_volume_ml(union),
        "lobe_volumes_ml": lobes,
        "sum_of_lobes_ml": float(sum(lobes)),
        "dropped_ml": dropped,
    }, {}


_RUNNERS = {"scan": _run_scan_job, "conventional": _run_conventional_job, "union": _run_union_job}


def run_job(job: dict) -> tuple[dict, dict]:
    """Run one job; returns (result, files). Picklable entry point for every executor.

    The result's ``timing`` gets the job's wall time (where the runner gave none), the CPU time
    of the process that ran it (``cpu_time_s``: on a machine shared with other work, CPU time
    over wall time says how much of a core the job got), the ``machine`` it ran on
    (:func:`rsv_drake.machine.cpu_tag`) and the ``code`` that computed it
    (:func:`rsv_drake.machine.code_version`): like the wall time, the last bits of a result
    depend on the CPU, and its numbers on the code, so a store filled on several machines or by
    several commits can say so.
    """
    import time

    from rsv_drake.machine import code_version, cpu_tag

    try:
        runner = _RUNNERS[job["kind"]]
    except KeyError:
        kind = job.get("kind")
        raise RsvError(f"unknown job kind {kind!r}: use scan, conventional or union") from None
    t0, c0 = time.monotonic(), time.process_time()
    result, files = runner(job)
    timing = result.setdefault("timing", {})
    timing.setdefault("wall_time_s", time.monotonic() - t0)
    timing["cpu_time_s"] = time.process_time() - c0
    timing["machine"] = cpu_tag()
    timing["code"] = code_version()
    return result, files


def machines_of(store: ResultStore, jobs: list[dict], key: str = "machine") -> dict[str, int]:
    """How many of the jobs' stored results each machine computed (``key="code"``: each code
    version), most first; ``not recorded`` for results stored before results named it."""
    return _count_tags(_stored(store, jobs), key)


def _stored(store: ResultStore, jobs: list[dict]) -> list[tuple[dict, dict]]:
    """(job, result) for the jobs with a stored result, in job order (one read each)."""
    pairs = ((job, store.result(job_id(job))) for job in jobs)
    return [(job, r) for job, r in pairs if r is not None]


def _count_tags(stored: list[tuple[dict, dict]], key: str) -> dict[str, int]:
    counts: dict[str, int] = {}
    for _, r in stored:
        tag = r.get("timing", {}).get(key, "not recorded")
        counts[tag] = counts.get(tag, 0) + 1
    return dict(sorted(counts.items(), key=lambda kv: -kv[1]))


class ResultStore:
    """Per-job results under ``DIR/scans/``: ``<id>.json`` plus ``<id>.<name>`` files; and
    ``DIR/runs.jsonl``, one line per run of the study into this store (:meth:`log_run`), so a
    study filled over several resumed runs still adds up its wall time."""

    def __init__(self, directory: str | Path):
        self.directory = Path(directory)
        self.scans = self.directory / "scans"
        self.runs_path = self.directory / "runs.jsonl"

    def count_done(self, jobs: list[dict]) -> int:
        return sum(self.done(job_id(j)) for j in jobs)

    def log_run(self, entry: dict) -> None:
        """Append one run's record (flushed and synced: the line survives the run's end)."""
        import os

        self.directory.mkdir(parents=True, exist_ok=True)
        with open(self.runs_path, "a") as fh:
            fh.write(json.dumps(entry, default=float) + "\n")
            fh.flush()
            os.fsync(fh.fileno())

    def runs(self) -> list[dict]:
        """The runs logged so far, oldest first; a line a crash cut short is left out."""
        if not self.runs_path.is_file():
            return []
        out = []
        for line in self.runs_path.read_text().splitlines():
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                continue
        return out

    def path(self, jid: str) -> Path:
        return self.scans / f"{jid}.json"

    def file(self, jid: str, name: str) -> Path:
        return self.scans / f"{jid}.{name}"

    def done(self, jid: str) -> bool:
        return self.path(jid).is_file()

    def load(self, jid: str) -> dict | None:
        p = self.path(jid)
        if not p.is_file():
            return None
        try:
            return json.loads(p.read_text())
        except json.JSONDecodeError as exc:
            raise RsvError(f"{p} is corrupt ({exc}); delete it to rerun that scan") from None

    def result(self, jid: str) -> dict | None:
        """The result dict of a finished job, or None."""
        record = self.load(jid)
        return None if record is None else record["result"]

    def save(self, jid: str, job: dict, result: dict, files: dict) -> None:
        """Write the files, then the JSON (atomically: a crash leaves no half-written result)."""
        self.scans.mkdir(parents=True, exist_ok=True)
        for name, data in files.items():
            write_bytes_atomic(self.file(jid, name), data, fsync=True)
        text = json.dumps({"id": jid, "job": job, "result": result}, indent=1, default=float)
        write_text_atomic(self.path(jid), text + "\n", fsync=True)


def stored_digest(store: ResultStore, jobs: list[dict]) -> dict:
    """What a study's report says of its stored jobs besides their volumes: ``scans_to_review``
    (:func:`scans_to_review`), ``machines`` and ``code`` versions (:func:`machines_of`) and the
    ``runs`` that filled the store (:meth:`ResultStore.runs`)."""
    stored = _stored(store, jobs)  # every result read once for all three
    return {
        "scans_to_review": _review(stored, 5),
        "machines": _count_tags(stored, "machine"),
        "code": _count_tags(stored, "code"),
        "runs": store.runs(),
    }


def scans_to_review(store: ResultStore, jobs: list[dict], largest_cuts: int = 5) -> dict:
    """The stored lobe scans a reader of a study's report should look at.

    Returns ``{"scans": [...], "n_scans", "n_cut", "median_cut_ml", "max_cut_ml"}``: every scan
    that failed or did not complete, then the ``largest_cuts`` scans with the most volume cut
    off as detached bodies (``dropped_ml``: the largest-body rule removed it from the lobe; with
    QuickNAT nearly every scan loses some speckle-sized false positives, so only the largest are
    listed, and the counts say how common cuts were). Each entry: ``scan`` (the job's name),
    ``status``, ``volume_ml``, ``dropped_ml``, ``completed``, ``error``.
    """
    return _review(_stored(store, [j for j in jobs if j["kind"] == "scan"]), largest_cuts)


def _review(stored: list[tuple[dict, dict]], largest_cuts: int) -> dict:
    entries = [
        {
            "scan": job["name"],
            "status": r["status"],
            "volume_ml": r.get("volume_ml"),
            "dropped_ml": r.get("dropped_ml"),
            "completed": r.get("completed"),
            "error": r.get("error", ""),
        }
        for job, r in stored
        if job["kind"] == "scan"
    ]

    def failed(e: dict) -> bool:
        return e["status"] != "ok" or e["completed"] is False

    bad = [e for e in entries if failed(e)]
    cuts = sorted(
        (e for e in entries if not failed(e) and (e["dropped_ml"] or 0.0) > 0.0),
        key=lambda e: -e["dropped_ml"],
    )
    sizes = [e["dropped_ml"] for e in cuts]
    return {
        "scans": bad + cuts[:largest_cuts],
        "n_scans": len(entries),
        "n_cut": len(cuts),
        "median_cut_ml": float(np.median(sizes)) if sizes else None,
        "max_cut_ml": max(sizes) if sizes else None,
    }
