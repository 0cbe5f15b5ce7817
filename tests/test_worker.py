"""The background Worker: jobs in order, errors in the caller's thread, CPU accounts."""

import threading
import time

import pytest

from rsv_drake.timing import CPU
from rsv_drake.worker import Worker, run_jobs_inline


def test_jobs_run_in_order_beside_the_caller_and_are_counted():
    w = Worker("test (worker)")
    CPU.reset()
    try:
        main = threading.get_ident()
        seen = []

        def job(i):
            seen.append((i, threading.get_ident()))
            t0 = time.thread_time()
            while time.thread_time() - t0 < 0.01:  # 10 ms of this thread's CPU
                pass
            return i * i

        for i in range(5):
            w.submit(job, i)
        assert w.busy
        assert w.drain() == [0, 1, 4, 9, 16]
        assert not w.busy and w.result() is None
        assert [i for i, _ in seen] == list(range(5))
        assert all(tid != main for _, tid in seen)
        assert w.stats.jobs == 5 and 0.05 <= w.stats.cpu_s < 0.2
        assert CPU.cpu_s["test (worker)"] == pytest.approx(w.stats.cpu_s)
        assert len(w.stats.latency_s) == 5 and min(w.stats.latency_s) >= 0.01
    finally:
        w.close()


def test_a_jobs_error_is_raised_where_its_result_is_taken():
    w = Worker("test (worker)")
    try:
        w.submit(lambda: 1 / 0)
        with pytest.raises(ZeroDivisionError):
            w.result(wait=True)
        w.submit(lambda: 7)
        assert w.result(wait=True) == (7,)
    finally:
        w.close()
    w.close()  # idempotent


def test_inline_jobs_run_at_submission_in_the_callers_thread_and_are_taken_as_threaded_ones():
    run_jobs_inline()
    try:
        w = Worker("test (worker)")
    finally:
        run_jobs_inline(False)
    seen = []
    w.submit(lambda: seen.append(threading.get_ident()) or 3)
    assert seen == [threading.get_ident()]  # done already, in this thread
    assert w.busy  # until its result is taken, as a thread's job
    assert w.result() == (3,) and not w.busy
    w.submit(lambda: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        w.result()
    assert w.stats.jobs == 2
    w.close()
    threaded = Worker("test (worker)")  # threads again after run_jobs_inline(False)
    try:
        assert not threaded.inline
    finally:
        threaded.close()
