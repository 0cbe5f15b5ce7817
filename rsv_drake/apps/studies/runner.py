"""Run a list of jobs through an executor into a :class:`~rsv_drake.apps.studies.jobs.ResultStore`.

Jobs whose result is stored are skipped (resume); each finished job is saved at once; a progress
line on stderr counts done, failed and remaining jobs with an estimate of the time left
(:func:`time_left`).
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass, field

from rsv_drake.apps.studies.executors import Executor
from rsv_drake.apps.studies.jobs import ResultStore, job_id, run_job
from rsv_drake.progress import ProgressLine


@dataclass
class RunStats:
    """What one :func:`run_jobs` call did."""

    total: int = 0
    skipped: int = 0  # already stored (resumed)
    ran: int = 0
    failed: int = 0  # stored with status failed (an outcome, e.g. a safety stop)
    errors: list[tuple[str, str]] = field(default_factory=list)  # (job id, error): not stored
    wall_s: float = 0.0


def time_left(
    durations: dict[str, list[float]],
    remaining: dict[str, int],
    workers: int | None,
    elapsed_s: float,
    done: int,
) -> float:
    """Estimated seconds until the remaining jobs are done.

    Args:
        durations: wall times of the finished jobs, by job kind.
        remaining: jobs still to finish, by kind.
        workers: how many jobs run at once (None: unknown).
        elapsed_s, done: the run's wall time so far and its finished jobs.

    With ``workers`` known and a finished job of every kind still to run, each remaining job
    costs its kind's mean wall time, spread over the workers: stable from the first result (the
    overall rate is not: with two workers the first result arrives after one whole job time while
    a second job is nearly done) and right for a study, whose quick 2D measurements and long
    scans mix. Otherwise the overall rate so far, ``elapsed_s / done`` per job.
    """
    left = {k: n for k, n in remaining.items() if n > 0}
    if workers and all(durations.get(k) for k in left):
        return sum(n * statistics.fmean(durations[k]) for k, n in left.items()) / workers
    return elapsed_s / max(done, 1) * sum(left.values())


class Progress:
    """A one-line progress display on stderr (``\\r``-updated).

    Args:
        label: what the jobs are.
        kinds: the kind of every job to run (``job["kind"]``), for :func:`time_left`.
        workers: how many jobs run at once, if known.
        enabled: False: count only, print nothing.
    """

    def __init__(
        self, label: str, kinds: list[str], workers: int | None = None, enabled: bool = True
    ):
        self.label, self.total, self.enabled, self.workers = label, len(kinds), enabled, workers
        self.remaining: dict[str, int] = {}
        for k in kinds:
            self.remaining[k] = self.remaining.get(k, 0) + 1
        self.durations: dict[str, list[float]] = {}
        self.done = self.failed = 0
        self.t0 = time.monotonic()
        self.line = ProgressLine(enabled=enabled, every_s=30.0)

    def update(self, failed: bool = False, kind: str = "job", seconds: float | None = None) -> None:
        """One more job done: its kind and, if known, its own wall time."""
        self.done += 1
        self.failed += int(failed)
        self.remaining[kind] = self.remaining.get(kind, 1) - 1
        if seconds is not None:
            self.durations.setdefault(kind, []).append(seconds)
        if not self.enabled:
            return
        elapsed = time.monotonic() - self.t0
        eta = time_left(self.durations, self.remaining, self.workers, elapsed, self.done)
        self.line.show(
            f"{self.label}: {self.done}/{self.total} done, {self.failed} failed, "
            f"{_hms(elapsed)} elapsed, about {_hms(eta)} left"
        )

    def close(self) -> None:
        self.line.close()


def _hms(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


def run_jobs(
    jobs: list[dict],
    store: ResultStore,
    executor: Executor,
    *,
    label: str = "jobs",
    progress: bool = True,
) -> RunStats:
    """Run the jobs not yet in ``store``; save each result as it arrives."""
    t0 = time.monotonic()
    ids = [job_id(j) for j in jobs]
    if len(set(ids)) != len(ids):
        raise ValueError("duplicate jobs in one run")
    todo = [j for j, i in zip(jobs, ids, strict=True) if not store.done(i)]
    stats = RunStats(total=len(jobs), skipped=len(jobs) - len(todo))
    bar = Progress(
        f"{label} ({stats.skipped} already done)" if stats.skipped else label,
        [j["kind"] for j in todo],
        executor.parallelism,
        progress,
    )

    def on_done(job: dict, result: dict, files: dict) -> None:
        store.save(job_id(job), job, result, files)
        stats.ran += 1
        failed = result.get("status") != "ok"
        stats.failed += int(failed)
        bar.update(failed, job["kind"], result.get("timing", {}).get("wall_time_s"))

    try:
        errors = executor.run(run_job, todo, on_done)
    finally:
        bar.close()
    stats.errors = [(job_id(j), e) for j, e in errors]
    stats.wall_s = time.monotonic() - t0
    return stats
