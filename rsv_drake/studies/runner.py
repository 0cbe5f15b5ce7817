"""Run a list of jobs through an executor into a :class:`~rsv_drake.studies.jobs.ResultStore`.

Jobs whose result is stored are skipped (resume); each finished job is saved at once; a progress
line on stderr counts done, failed and remaining jobs with an estimate of the time left.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

from rsv_drake.studies.executors import Executor
from rsv_drake.studies.jobs import ResultStore, job_id, run_job


@dataclass
class RunStats:
    """What one :func:`run_jobs` call did."""

    total: int = 0
    skipped: int = 0  # already stored (resumed)
    ran: int = 0
    failed: int = 0  # stored with status failed (an outcome, e.g. a safety stop)
    errors: list[tuple[str, str]] = field(default_factory=list)  # (job id, error): not stored
    wall_s: float = 0.0


class Progress:
    """A one-line progress display on stderr (``\\r``-updated)."""

    def __init__(self, label: str, total: int, enabled: bool = True):
        self.label, self.total, self.enabled = label, total, enabled
        self.done = self.failed = 0
        self.t0 = time.monotonic()

    def update(self, failed: bool = False) -> None:
        self.done += 1
        self.failed += int(failed)
        if not self.enabled:
            return
        elapsed = time.monotonic() - self.t0
        eta = elapsed / self.done * (self.total - self.done)
        print(
            f"\r{self.label}: {self.done}/{self.total} done, {self.failed} failed, "
            f"{_hms(elapsed)} elapsed, about {_hms(eta)} left   ",
            end="",
            file=sys.stderr,
            flush=True,
        )

    def close(self) -> None:
        if self.enabled and self.total:
            print(file=sys.stderr, flush=True)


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
        f"{label} ({stats.skipped} already done)" if stats.skipped else label, len(todo), progress
    )

    def on_done(job: dict, result: dict, files: dict) -> None:
        store.save(job_id(job), job, result, files)
        stats.ran += 1
        failed = result.get("status") != "ok"
        stats.failed += int(failed)
        bar.update(failed)

    try:
        errors = executor.run(run_job, todo, on_done)
    finally:
        bar.close()
    stats.errors = [(job_id(j), e) for j, e in errors]
    stats.wall_s = time.monotonic() - t0
    return stats
