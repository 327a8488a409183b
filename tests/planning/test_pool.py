"""WorkerPool: results, errors, crashes, timeouts, queueing, clean shutdown, start failures.

Real processes and real time: deadlines are short where a job must be stopped and generous
(10 s and more) wherever a job must succeed, so a slow machine never turns a pass into a fail.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterator

import pytest

from planning.pool import JobHandle, JobResult, PoolClosedError, PoolStartError, WorkerPool
from tests.planning import pool_jobs

# Liveness bounds only: spawning a worker takes about 0.3-1 s here.
START_TIMEOUT_S = 30.0
JOB_DEADLINE_S = 20.0
GATHER_S = 30.0


def assert_gone(pids: list[int]) -> None:
    for pid in pids:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)


@pytest.fixture(scope="module")
def pool() -> Iterator[WorkerPool]:
    """One warmed-up pool of two workers shared by the tests that leave it healthy (spawning
    is the slow part). Each test leaves it with both workers serving."""
    with WorkerPool(
        2, pool_jobs.init_state, (3.0,), start_timeout_s=START_TIMEOUT_S, hang_grace_s=1.0
    ) as p:
        p.warm_up()
        yield p


def run(
    pool: WorkerPool, fn: Callable[..., object], *args: object, deadline_s: float = JOB_DEADLINE_S
) -> JobResult:
    """Submit one job and gather it."""
    (result,) = pool.gather([pool.submit(fn, *args, deadline_s=deadline_s)], GATHER_S)
    return result


def test_results_come_back_in_order_and_use_the_initializers_state(pool: WorkerPool) -> None:
    handles = [pool.submit(pool_jobs.scaled, float(x), deadline_s=JOB_DEADLINE_S) for x in range(6)]
    results = pool.gather(handles, GATHER_S)
    assert [r.job_id for r in results] == [h.job_id for h in handles]
    assert [r.status for r in results] == ["ok"] * 6
    assert [r.value for r in results] == [3.0 * x for x in range(6)]
    assert all(r.error == "" and r.elapsed_s >= 0.0 for r in results)
    # Every job ran in one of the pool's workers, with the state that worker built.
    pids = {
        r.value
        for r in pool.gather(
            [pool.submit(pool_jobs.worker_pid, deadline_s=JOB_DEADLINE_S) for _ in range(4)],
            GATHER_S,
        )
    }
    assert pids <= set(pool.worker_pids())


def test_an_exception_gives_error_with_the_traceback_and_the_worker_stays(pool: WorkerPool) -> None:
    pids_before = pool.worker_pids()
    result = run(pool, pool_jobs.raises, "bad finger")
    assert result.status == "error"
    assert result.value is None
    assert "ValueError: bad finger" in result.error
    assert "Traceback" in result.error
    assert run(pool, pool_jobs.scaled, 2.0).value == 6.0
    assert pool.worker_pids() == pids_before


@pytest.mark.parametrize(
    ("job", "args", "why"),
    [(pool_jobs.hard_exit, (1,), "exit code 1"), (pool_jobs.segfault, (), "SIGSEGV")],
    ids=["os._exit", "segfault"],
)
def test_a_worker_dying_mid_job_gives_crashed_and_is_replaced(
    pool: WorkerPool, job: Callable[..., object], args: tuple[object, ...], why: str
) -> None:
    pids_before = set(pool.worker_pids())
    replaced_before = pool.stats.replaced
    result = run(pool, job, *args)
    assert result.status == "crashed"
    assert why in result.error
    assert pool.stats.replaced == replaced_before + 1
    pids_after = set(pool.worker_pids())
    assert len(pids_after) == 2
    assert len(pids_before & pids_after) == 1  # exactly one worker was replaced
    results = pool.gather(
        [pool.submit(pool_jobs.scaled, 1.0, deadline_s=JOB_DEADLINE_S) for _ in range(4)], GATHER_S
    )
    assert [r.status for r in results] == ["ok"] * 4
    assert_gone(list(pids_before - pids_after))


def outlast_the_hang_grace(pool: WorkerPool) -> None:
    """Keep the pool pumping (a job on the other worker) until a worker whose job timed out
    just now is past its hang grace (1 s), so that it is replaced before the next test."""
    assert run(pool, pool_jobs.sleep_then, 1.5, 0.0).status == "ok"


def test_a_job_past_its_deadline_times_out_and_the_pool_still_serves(pool: WorkerPool) -> None:
    pids_before = set(pool.worker_pids())
    replaced_before = pool.stats.replaced
    # The job would sleep 60 s; the gather's 30 s bound proves the caller was not kept.
    result = run(pool, pool_jobs.sleep_then, 60.0, 1.0, deadline_s=0.5)
    assert result.status == "timeout"
    assert result.value is None
    assert "deadline" in result.error
    results = pool.gather(
        [pool.submit(pool_jobs.scaled, 1.0, deadline_s=JOB_DEADLINE_S) for _ in range(4)], GATHER_S
    )
    assert [r.status for r in results] == ["ok"] * 4
    # Not back within the hang grace: hung, so replaced.
    outlast_the_hang_grace(pool)
    pids_after = set(pool.worker_pids())
    assert len(pids_after) == 2 and len(pids_before & pids_after) == 1
    assert pool.stats.replaced == replaced_before + 1
    assert_gone(list(pids_before - pids_after))


def test_the_gathers_overall_deadline_bounds_the_wait(pool: WorkerPool) -> None:
    slow = pool.submit(pool_jobs.sleep_then, 60.0, 1.0, deadline_s=120.0)
    fast = pool.submit(pool_jobs.scaled, 1.0, deadline_s=JOB_DEADLINE_S)
    slow_result, fast_result = pool.gather([slow, fast], 1.0)
    assert slow_result.status == "timeout"
    assert fast_result.status == "ok"
    assert run(pool, pool_jobs.scaled, 1.0).status == "ok"
    outlast_the_hang_grace(pool)


def test_more_jobs_than_workers_all_complete(pool: WorkerPool) -> None:
    handles = [
        pool.submit(pool_jobs.sleep_then, 0.05, float(x), deadline_s=JOB_DEADLINE_S)
        for x in range(10)
    ]
    results = pool.gather(handles, GATHER_S)
    assert [r.status for r in results] == ["ok"] * 10
    assert [r.value for r in results] == [float(x) for x in range(10)]


def test_a_job_can_time_out_while_queued_without_killing_anyone(pool: WorkerPool) -> None:
    pids_before = pool.worker_pids()
    blockers = [
        pool.submit(pool_jobs.sleep_then, 1.5, 0.0, deadline_s=JOB_DEADLINE_S) for _ in range(2)
    ]
    queued = pool.submit(pool_jobs.scaled, 1.0, deadline_s=0.2)
    queued_result, *blocker_results = pool.gather([queued, *blockers], GATHER_S)
    assert queued_result.status == "timeout"
    assert "queued" in queued_result.error
    assert [r.status for r in blocker_results] == ["ok", "ok"]
    assert pool.worker_pids() == pids_before


def test_a_result_is_handed_out_once(pool: WorkerPool) -> None:
    handle = pool.submit(pool_jobs.scaled, 1.0, deadline_s=JOB_DEADLINE_S)
    pool.gather([handle], GATHER_S)
    with pytest.raises(KeyError):
        pool.gather([handle], GATHER_S)
    with pytest.raises(KeyError):
        pool.gather([JobHandle(10**9, 0, 0)], GATHER_S)
    twice = pool.submit(pool_jobs.scaled, 1.0, deadline_s=JOB_DEADLINE_S)
    with pytest.raises(ValueError, match="once"):
        pool.gather([twice, twice], GATHER_S)
    assert pool.gather([twice], GATHER_S)[0].status == "ok"


def test_close_leaves_no_child_processes() -> None:
    # A short stop timeout: the busy worker below ignores the stop message, and the test need
    # not wait the default 2 s before close() terminates it.
    pool = WorkerPool(
        2, pool_jobs.init_state, (1.0,), start_timeout_s=START_TIMEOUT_S, stop_timeout_s=0.3
    )
    pool.warm_up()
    # A busy worker too: close() must not wait for the job (it would take 60 s).
    pool.submit(pool_jobs.sleep_then, 60.0, 0.0, deadline_s=120.0)
    pool.gather([pool.submit(pool_jobs.scaled, 1.0, deadline_s=JOB_DEADLINE_S)], GATHER_S)
    pids = pool.worker_pids()
    assert len(pids) == 2
    pool.close()
    pool.close()  # idempotent
    assert_gone(pids)
    assert not [p for p in multiprocessing.active_children() if p.pid in pids]
    with pytest.raises(PoolClosedError):
        pool.submit(pool_jobs.scaled, 1.0, deadline_s=1.0)


def test_an_initializer_that_raises_gives_pool_start_error() -> None:
    pool = WorkerPool(2, pool_jobs.init_raises, ("no URDF",), start_timeout_s=START_TIMEOUT_S)
    spawned = pool.worker_pids()
    assert len(spawned) == 2
    with pytest.raises(PoolStartError, match="no URDF"):
        pool.warm_up()
    # warm_up closed the pool on the way out: nothing is left running.
    assert_gone(spawned)
    assert not [p for p in multiprocessing.active_children() if p.pid in spawned]


def test_unpicklable_jobs_fail_in_the_caller(pool: WorkerPool) -> None:
    with pytest.raises(Exception, match=r"(?i)pickle"):
        pool.submit(lambda state: state, deadline_s=1.0)


def one_worker_on(fake_ns: list[int], scale: float, **kw: float) -> WorkerPool:
    """A one-worker pool whose deadlines are read on fake_ns[0] (advanced by the test)."""
    return WorkerPool(
        1,
        pool_jobs.init_state,
        (scale,),
        start_timeout_s=START_TIMEOUT_S,
        stop_timeout_s=0.3,
        clock_ns=lambda: fake_ns[0],
        **kw,
    )


def test_deadlines_are_read_on_the_injected_clock() -> None:
    """A queued job times out when the injected clock says so, whatever real time has passed."""
    fake_ns = [0]
    with one_worker_on(fake_ns, 1.0) as pool:
        pool.warm_up()
        busy = pool.submit(pool_jobs.sleep_then, 1.0, 7.0, deadline_s=1000.0)
        queued = pool.submit(pool_jobs.scaled, 1.0, deadline_s=5.0)
        fake_ns[0] += 10 * 10**9  # 10 s on the pool's clock, none in real time
        (queued_result,) = pool.gather([queued], 1000.0)
        assert queued_result.status == "timeout"
        assert queued_result.elapsed_s == pytest.approx(10.0)
        (busy_result,) = pool.gather([busy], 1000.0)
        assert busy_result.status == "ok" and busy_result.value == 7.0
        assert pool.capacity == 1 and pool.stats.replaced == 0


def test_a_late_worker_that_comes_back_is_kept_and_a_hung_one_is_replaced(tmp_path) -> None:
    """A job past its deadline ends `timeout` at once; its worker is replaced only when it is
    not back within the hang grace. Timed on an injected clock, the late job released by the
    test: real time plays no part."""
    release = tmp_path / "release"
    fake_ns = [0]
    with one_worker_on(fake_ns, 3.0, hang_grace_s=10.0) as pool:
        pool.warm_up()
        (pid,) = pool.worker_pids()
        late = pool.submit(pool_jobs.wait_for_file, str(release), 1.0, deadline_s=5.0)
        fake_ns[0] += 6 * 10**9
        (late_result,) = pool.gather([late], 1000.0)
        assert late_result.status == "timeout" and "unless back in 10 s" in late_result.error
        release.touch()
        # It comes back (its result discarded) and serves the next job: nobody was killed.
        (after,) = pool.gather([pool.submit(pool_jobs.scaled, 2.0, deadline_s=1000.0)], 1000.0)
        assert after.status == "ok" and after.value == 6.0
        assert pool.worker_pids() == [pid]
        assert pool.stats.late_back == 1 and pool.stats.replaced == 0
        # A hung one: still busy past the grace, so replaced, and the new worker serves.
        hung = pool.submit(pool_jobs.sleep_then, 3600.0, 1.0, deadline_s=5.0)
        fake_ns[0] += 6 * 10**9
        assert pool.gather([hung], 1000.0)[0].status == "timeout"
        assert pool.worker_pids() == [pid]  # within its grace
        fake_ns[0] += 11 * 10**9
        pool.poll()  # an idle owner's look after the pool: no gather needed to replace it
        assert pool.stats.replaced == 1
        (served,) = pool.gather([pool.submit(pool_jobs.scaled, 1.0, deadline_s=1000.0)], 1000.0)
        assert served.status == "ok" and served.value == 3.0
        assert pool.stats.replaced == 1 and pool.stats.late_back == 1
        (new_pid,) = pool.worker_pids()
        assert new_pid != pid
        assert_gone([pid])


def test_a_replacement_worker_runs_nicer_than_the_first_ones() -> None:
    """The kernel's own account of each worker's priority: the first workers run at the
    owner's, a replacement for a dead one `respawn_nice` below it (its warm-up must not take
    the CPU from what moves the hand)."""
    mine = os.getpriority(os.PRIO_PROCESS, 0)
    with WorkerPool(
        1, pool_jobs.init_state, (1.0,), start_timeout_s=START_TIMEOUT_S, respawn_nice=3
    ) as pool:
        pool.warm_up()
        (first,) = pool.worker_pids()
        assert os.getpriority(os.PRIO_PROCESS, first) == mine
        assert run(pool, pool_jobs.hard_exit, 1).status == "crashed"
        assert run(pool, pool_jobs.scaled, 1.0).status == "ok"  # the replacement serves
        (second,) = pool.worker_pids()
        assert second != first
        assert os.getpriority(os.PRIO_PROCESS, second) == min(mine + 3, 19)
    with pytest.raises(ValueError, match="respawn_nice"):
        WorkerPool(1, None, start_timeout_s=START_TIMEOUT_S, respawn_nice=20)
    with pytest.raises(ValueError, match="hang_grace_s"):
        WorkerPool(1, None, start_timeout_s=START_TIMEOUT_S, hang_grace_s=-1.0)
