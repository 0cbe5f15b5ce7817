"""Executors: run study jobs in parallel, locally or on a Ray cluster, with the same results.

An executor takes a job function (:func:`~.jobs.run_job`) and a list of jobs and
calls ``on_done(job, result, files)`` in the calling process as each job finishes (in completion
order). Jobs are deterministic for their parameters, so the executor changes only the wall time.

- :class:`LocalPoolExecutor`: a ``concurrent.futures`` process pool (spawned workers; default one
  per core), each worker with one thread for torch, numba and BLAS, so N workers use N cores.
  ``max_workers=1`` runs the jobs in this process (no pool).
- :class:`RayExecutor`: the same function as Ray tasks (``num_cpus=1`` each).
  ``address=None`` starts a private local Ray (``num_cpus`` CPUs, no dashboard, usage statistics
  off); an address (``auto``, ``host:6379``, ``ray://host:10001``) joins a running cluster, whose
  nodes must have rsv_drake installed. Joining checks first that the address answers and
  authenticates as the cluster asks (token authentication, :mod:`~.ray_cluster`), each problem
  one line. Files come back through Ray, so workers need no shared filesystem; each result's
  ``timing.ray_node`` names the node that computed it.

Interrupting (Ctrl-C, or SIGTERM as a batch scheduler sends at its time limit) stops the
submission and terminates the workers; results already delivered are kept by the caller.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator

from rsv_drake.errors import RsvError, Terminated
from rsv_drake.machine import usable_cpus

OnDone = Callable[[dict, dict, dict], None]
JobFn = Callable[[dict], tuple]

_SINGLE_THREAD_ENV = {
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "NUMBA_NUM_THREADS": "1",
}


# glibc malloc: a worker keeps up to this much freed memory instead of handing it back to the
# kernel, which must clear every page again when it is asked for the next time (each scan frees
# and reallocates the same frame-sized and volume-sized arrays).
_MALLOC_KEEP = {
    -1: 512 << 20,  # M_TRIM_THRESHOLD: trim the heap top only beyond 512 MiB free
    -2: 64 << 20,  # M_TOP_PAD: grow the heap in 64 MiB steps
    -3: 32 << 20,  # M_MMAP_THRESHOLD: blocks below 32 MiB (glibc's maximum) come from the heap
}


def _keep_freed_memory() -> None:
    try:
        import ctypes

        libc = ctypes.CDLL(None)
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc: leave the allocator as it is
        return
    for param, value in _MALLOC_KEEP.items():
        mallopt(param, value)


def single_thread_worker() -> None:
    """Worker initializer: one thread for BLAS, numba and torch (one core per worker), the
    scan's perception and compounding in its own thread (the same results: their latencies are
    modelled), and a malloc that keeps freed memory for the next scan."""
    from rsv_drake.worker import run_jobs_inline

    os.environ.update(_SINGLE_THREAD_ENV)
    run_jobs_inline()
    _keep_freed_memory()
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover - torch is a dependency
        pass


@contextlib.contextmanager
def sigterm_interrupts() -> Iterator[None]:
    """Within this block SIGTERM raises :class:`Terminated` in the main thread, so a pool can
    terminate its workers on the way out instead of leaving them to finish their jobs unseen.

    Python's default for SIGTERM is to die at once, without ``finally`` blocks. Outside the main
    thread (where no handler can be set) this does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def _raise(signum, frame):
        signal.signal(signal.SIGTERM, previous)  # a second SIGTERM while cleaning up: the default
        raise Terminated("SIGTERM")

    previous = signal.signal(signal.SIGTERM, _raise)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


class JobError(RuntimeError):
    """A job raised an unexpected exception (a bug): its id and the original error."""


class Executor(ABC):
    """Runs jobs and reports each result as it arrives."""

    name = "executor"

    @property
    def parallelism(self) -> int | None:
        """How many jobs run at once (None: unknown); for the progress line's estimate."""
        return None

    @abstractmethod
    def run(self, fn: JobFn, jobs: list[dict], on_done: OnDone) -> list[tuple[dict, str]]:
        """Run ``fn(job)`` for every job; ``on_done(job, result, files)`` per finished job.

        Returns the jobs that raised (job, error text); the others are all delivered.
        """

    def describe(self) -> dict:
        """Where the jobs run, for the run's record (a cluster's address, nodes, CPUs,
        authentication); empty for a local pool."""
        return {}

    def close(self) -> None:  # noqa: B027 - most executors hold nothing to release
        """Release the workers (idempotent)."""


class LocalPoolExecutor(Executor):
    """A local process pool (module docstring)."""

    name = "local"

    def __init__(self, max_workers: int | None = None):
        n = usable_cpus() if max_workers is None else int(max_workers)
        if n < 1:
            raise RsvError(f"--workers must be at least 1, got {n}")
        self.max_workers = n

    @property
    def parallelism(self) -> int:
        return self.max_workers

    def run(self, fn: JobFn, jobs: list[dict], on_done: OnDone) -> list[tuple[dict, str]]:
        errors: list[tuple[dict, str]] = []
        if not jobs:
            return errors
        if self.max_workers == 1:
            for job in jobs:
                try:
                    result, files = fn(job)
                except RsvError:
                    raise
                except Exception as exc:  # a bug in one job: report it, run the others
                    errors.append((job, f"{type(exc).__name__}: {exc}"))
                    continue
                on_done(job, result, files)
            return errors
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        # spawn, not fork: the parent may hold Drake, torch and numba threads
        pool = ProcessPoolExecutor(
            max_workers=min(self.max_workers, len(jobs)),
            mp_context=mp.get_context("spawn"),
            initializer=single_thread_worker,
        )
        with sigterm_interrupts():
            try:
                self._collect(pool, fn, jobs, on_done, errors)
            except BaseException:
                # Ctrl-C, SIGTERM or a setup error: stop now (terminate, or a worker inside Drake's
                # C++ loop would finish its scan first, unseen)
                workers = list(getattr(pool, "_processes", {}).values())
                pool.shutdown(wait=False, cancel_futures=True)
                for proc in workers:
                    proc.terminate()
                raise
        pool.shutdown(wait=True)
        return errors

    @staticmethod
    def _collect(pool, fn: JobFn, jobs: list[dict], on_done: OnDone, errors: list) -> None:
        from concurrent.futures import FIRST_COMPLETED, wait

        pending = {pool.submit(fn, job): job for job in jobs}
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                job = pending.pop(fut)
                try:
                    result, files = fut.result()
                except RsvError:
                    raise
                except Exception as exc:
                    errors.append((job, f"{type(exc).__name__}: {exc}"))
                    continue
                on_done(job, result, files)


class RayExecutor(Executor):
    """Ray tasks on a local or remote cluster (module docstring)."""

    name = "ray"

    def __init__(self, address: str | None = None, num_cpus: int | None = None):
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        try:
            import ray
        except ImportError:
            raise RsvError("--executor ray needs Ray: pip install 'ray==2.60.0'") from None
        self._ray = ray
        self._started = False
        if address == "local":  # Ray's word for a new local Ray
            address = None
        self.address = address
        self.authentication: str | None = None
        if not ray.is_initialized():
            kwargs = {
                "include_dashboard": False,
                "log_to_driver": False,
                "configure_logging": False,
            }
            if address:
                kwargs.update(self._join(address))
            else:
                kwargs["num_cpus"] = num_cpus or usable_cpus()
                # local workers import rsv_drake the way this process does
                kwargs["runtime_env"] = {"env_vars": _worker_env()}
            for attempt in range(3):
                try:
                    ray.init(**kwargs)
                    break
                except Exception as exc:  # noqa: BLE001 - Ray raises a bare Exception here
                    ray.shutdown()
                    if address:
                        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
                        raise RsvError(
                            f"cannot join the Ray cluster at {self.address!r} "
                            f"({type(exc).__name__}: {first}): run rsv on a node of the "
                            "cluster (or use ray://head:10001), with the Ray version the "
                            "cluster runs"
                        ) from None
                    # a local raylet has 30 s (fixed in Ray) to register: on a loaded machine
                    # it can miss that; start afresh
                    if "timed out during startup" not in str(exc) or attempt == 2:
                        raise
            self._started = True

    def _join(self, address: str) -> dict:
        """Checks before joining a running cluster (one line each) and ``ray.init`` arguments."""
        from rsv_drake.apps.studies import ray_cluster as rc

        if address == "auto":
            address = rc.resolve_auto()
        self.address = address
        rc.check_reachable(address)
        kwargs = {"address": address}
        if address.startswith("ray://"):
            return kwargs  # Ray Client: its server, not the GCS, answers there
        self.authentication = rc.prepare_authentication(address)
        host, _ = rc.split_address(address)
        if _is_loopback(host):
            # a cluster started on this machine's loopback address (as `ray start --head
            # --node-ip-address=127.0.0.1` says): this driver's node is that address too
            kwargs["_node_ip_address"] = host
        return kwargs

    def describe(self) -> dict:
        if not self._ray.is_initialized():
            return {}
        nodes = [n for n in self._ray.nodes() if n.get("Alive")]
        return {
            "address": self.address or "local",
            "nodes": len(nodes),
            "cpus": int(self._ray.cluster_resources().get("CPU", 0)),
            "authentication": self.authentication or _local_auth_mode(),
        }

    @property
    def parallelism(self) -> int | None:
        # every task asks for one CPU
        cpus = self._ray.cluster_resources().get("CPU", 0) if self._ray.is_initialized() else 0
        return int(cpus) or None

    def run(self, fn: JobFn, jobs: list[dict], on_done: OnDone) -> list[tuple[dict, str]]:
        ray = self._ray
        errors: list[tuple[dict, str]] = []
        if not jobs:
            return errors
        remote = ray.remote(num_cpus=1, max_retries=0)(_ray_task)
        pending = {remote.remote(fn, job): job for job in jobs}
        try:
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    job = pending.pop(ref)
                    try:
                        result, files = ray.get(ref)
                    except ray.exceptions.RayTaskError as exc:
                        cause = exc.cause if getattr(exc, "cause", None) is not None else exc
                        if isinstance(cause, RsvError):
                            raise RsvError(str(cause)) from None
                        errors.append((job, f"{type(cause).__name__}: {cause}"))
                        continue
                    on_done(job, result, files)
        except BaseException:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise
        return errors

    def close(self) -> None:
        if self._started:
            self._ray.shutdown()
            self._started = False


def _ray_task(fn: JobFn, job: dict):
    import ray

    single_thread_worker()
    result, files = fn(job)
    # wall-clock and placement facts live in timing, outside what comparable() compares
    result.setdefault("timing", {})["ray_node"] = ray.get_runtime_context().get_node_id()
    return result, files


def _is_loopback(host: str) -> bool:
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _local_auth_mode() -> str:
    from ray._raylet import AuthenticationMode, get_authentication_mode

    return "token" if get_authentication_mode() == AuthenticationMode.TOKEN else "disabled"


def _worker_env() -> dict:
    env = dict(_SINGLE_THREAD_ENV)
    for name in ("PYTHONPATH", "RSV_CACHE_DIR"):
        if os.environ.get(name):
            env[name] = os.environ[name]
    return env


def make_executor(
    kind: str = "local", *, workers: int | None = None, address: str | None = None
) -> Executor:
    """``local`` (a process pool of ``workers``, default all cores) or ``ray`` (at ``address``,
    or a private local Ray with ``workers`` CPUs)."""
    if kind == "local":
        if address:
            raise RsvError("--address is for --executor ray")
        return LocalPoolExecutor(workers)
    if kind == "ray":
        return RayExecutor(address=address, num_cpus=workers)
    raise RsvError(f"unknown executor {kind!r}: use local or ray")
