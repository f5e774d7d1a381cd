"""Work beside the caller (``threads.beside``, ``threads.Lane``): the jobs' core accounting, their
order, the caller taking a job not begun, kept threads and a forked child's own pool."""
import os

import pytest

from skelanim.runtime import _kernels

pytestmark = pytest.mark.skipif(not _kernels.available(), reason="numba missing: only the NumPy path exists")


def test_a_job_beside_holds_a_core_until_it_returns(threads2):
    """threads.beside: the job's kernels run at one thread and the caller's at one fewer while it
    runs (never two OpenMP teams on two cores); the core comes back when it returns or raises."""
    import threading
    from skelanim import threads
    from skelanim.runtime import _parallel_kernels
    n = threads.get_threads()
    assert n >= 2 and threads.kernel_threads() == n
    started, release = threading.Event(), threading.Event()

    def job():
        started.set()
        release.wait(10)
        return threads.kernel_threads(), _parallel_kernels._blocks(1000)
    fut = threads.beside(job)
    assert started.wait(10)
    assert threads.kernel_threads() == n - 1
    assert _parallel_kernels._blocks(1000) == (0 if n == 2 else n - 1)
    release.set()
    assert fut.result(10) == (1, 0)             # the per-character kernels take their one-thread path
    assert threads.kernel_threads() == n

    def bad():
        raise ValueError("no")
    with pytest.raises(ValueError):
        threads.beside(bad).result(10)
    assert threads.kernel_threads() == n
    # a Lane (the encoder's jobs beside) runs a job inline where this thread has a single core to give
    inner = threads.beside(lambda: (threads.Lane().submit(threading.get_ident).result(),
                                    threading.get_ident())).result(10)
    assert inner[0] == inner[1]


def test_a_lane_runs_its_jobs_in_order_beside_and_the_caller_takes_those_not_begun(threads2):
    """threads.Lane: jobs run one at a time beside the caller, in the order given, holding one core
    while any runs; a job not begun when its result is wanted runs in the caller (not after the
    jobs before it); cancel drops a job not begun; errors come back from .result(); with one
    thread every job runs at once, in the caller."""
    import threading
    from skelanim import threads
    n = threads.get_threads()
    lane = threads.Lane()
    gate, began = threading.Event(), threading.Event()
    ran = []

    def first():
        began.set()
        gate.wait(10)
        ran.append(("first", threading.get_ident()))
        return threads.kernel_threads()
    a = lane.submit(first)
    b = lane.submit(lambda: ran.append(("second", threading.get_ident())) or "b")
    c = lane.submit(lambda: ran.append(("third", threading.get_ident())))
    d = lane.submit(lambda: 1 / 0)
    assert began.wait(10)
    assert threads.kernel_threads() == n - 1             # the lane holds a core while it drains
    assert c.cancel() and not a.cancel()
    from concurrent.futures import CancelledError
    with pytest.raises(CancelledError):
        c.result(1)
    assert b.result(10) == "b" and ran == [("second", threading.get_ident())]   # taken by the caller
    gate.set()
    assert a.result() == 1 and ran[1][0] == "first" and ran[1][1] != threading.get_ident()
    with pytest.raises(ZeroDivisionError):
        d.result()
    assert [r[0] for r in ran] == ["second", "first"]     # the cancelled job never ran
    for _ in range(100):
        if threads.kernel_threads() == n:
            break
        import time
        time.sleep(0.01)
    assert threads.kernel_threads() == n                 # the core is back once the lane is empty
    threads.set_threads(1)
    try:
        t = threads.Lane().submit(threading.get_ident)
        assert t.begun and t.result() == threading.get_ident()
    finally:
        threads.set_threads(n)


def test_jobs_beside_reuse_their_threads_and_a_forked_child_gets_its_own(threads2):
    """threads.beside keeps its threads between jobs (a new thread per job made the caller wait for
    it to take the interpreter: ~2 ms of each 2-thread compression); a thread back in the pool has
    no core held and no one-thread mark left; a forked child, whose copy of the pool has no threads,
    starts its own (else its first job would wait forever)."""
    import threading
    from skelanim import threads
    n = threads.get_threads()
    first = threads.beside(lambda: threading.current_thread().name).result(10)    # (idents are reused)
    again = threads.beside(lambda: (threading.current_thread().name, threads.kernel_threads())).result(10)
    assert again == (first, 1)
    assert threads.kernel_threads() == n and threads._held == 0
    assert getattr(threads._mine, "n", None) is None          # the caller's own mark untouched
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:                                              # the child: a job must run, and soon
        try:
            ok = threads.beside(lambda: 42).result(10) == 42
        except BaseException:
            ok = False
        os.write(w, b"1" if ok else b"0")
        os._exit(0)
    os.close(w)
    _, status = os.waitpid(pid, 0)
    assert os.read(r, 1) == b"1" and status == 0, "a job beside in a forked child did not run"
    os.close(r)
