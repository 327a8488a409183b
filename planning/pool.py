"""A small pool of spawned worker processes for per-finger planning jobs, with per-job deadlines.

Why not `concurrent.futures.ProcessPoolExecutor`: it breaks as a whole when one worker dies
(every pending future fails with `BrokenProcessPool`), and it cannot stop a running job. A
planner that is late must not hold a finger's worker hostage, and a segfault in a native
library must cost one job, not the pool. So each worker here owns one duplex `Pipe`, and the
pool can kill and replace exactly one worker:

- a job that passes its deadline ends `timeout` at once for its caller. Its worker gets
  `hang_grace_s` more to come back (a job that checks its own budget, as a finger's does, is
  late only because the machine was busy, and returns soon after); if it has not by then it
  is hung, and is terminated (then killed) and a fresh worker spawned in its place,
  re-running the initializer. Killing at the deadline itself made a loaded machine worse: a
  respawn costs a warm-up (about a second of CPU on two cores), which made the next plan's
  jobs late, whose workers were killed in turn (a daemon under test starved its simulator so
  that each approach faulted, and the grasp gave up);
- a worker that dies mid-job (segfault, `os._exit`) ends its job `crashed`, and is replaced the
  same way;
- an exception inside the job ends it `error` with the traceback text; the worker stays.

A replacement runs `respawn_nice` nicer than the pool's owner, for the rest of its life (an
unprivileged process cannot raise its priority back). Its start (an interpreter, the imports,
the initializer: about a second of CPU) comes while the hand may be moving, and at the owner's
priority it took the CPU from the processes that move it: a daemon's simulator ran at half
speed for that second, so each approach tripped the tracking check. So after a crash or a
hang its finger plans below perception's priority until the daemon restarts.

Every worker uses the `spawn` start method (zenoh and other native libraries break under fork).
The initializer runs once per worker and its return value (say, a loaded hand model) is the
`state` passed to every job that worker runs: the expensive warm-up happens at start, not per
job. Jobs are `(fn, args)` with `fn` a picklable module-level function called as
`fn(state, *args)`.

The pool is driven by its caller: `submit` only queues, and the work of dispatching, reading
results and enforcing deadlines happens inside `warm_up`, `gather` and `poll` (the same
without waiting, for an owner that is idle between gathers), which wait on the pipes
and the process sentinels with `multiprocessing.connection.wait`. There is no background thread,
so there is nothing to race with and nothing left running after `close`.

This module does process management and pipes only: no sockets, no files, no asyncio.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import time
import traceback
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import Enum
from multiprocessing.connection import Connection, wait
from multiprocessing.process import BaseProcess
from multiprocessing.reduction import ForkingPickler
from types import TracebackType
from typing import Any, Literal, Self

JobStatus = Literal["ok", "error", "timeout", "crashed"]

# With an injected clock the pool's notion of "now" need not advance with real time, so a wait
# computed from it could sleep for far too long in real time. Capping each wait keeps the
# deadline checks running at least this often whatever the clock; with the real clock it only
# costs a rare extra wake-up.
_MAX_WAIT_S = 0.25
_NS_PER_S = 1_000_000_000

# Messages from a worker to the pool, first element is the tag.
_READY = "ready"
_INIT_ERROR = "init_error"
_RESULT = "result"


class PoolStartError(RuntimeError):
    """A worker could not start: its initializer raised, it died, or it was not ready in time."""


class PoolClosedError(RuntimeError):
    """The pool was used after `close()`."""


@dataclass(frozen=True)
class JobHandle:
    """A submitted job. Pass it to `WorkerPool.gather` to get its `JobResult`.

    `submitted_ns` and `deadline_ns` are on the pool's (monotonic) clock.
    """

    job_id: int
    submitted_ns: int
    deadline_ns: int


@dataclass(frozen=True)
class JobResult:
    """How a job ended.

    status: `ok` (value is fn's return value), `error` (fn raised; error is the traceback
    text), `timeout` (the job's deadline or the gather's deadline passed; a running job's worker
    is replaced unless it is back within the pool's hang grace), `crashed` (the worker died
    during the job, or no worker was left to run it; error says which). `elapsed_s` counts
    from submit to the end, on the pool's clock.
    """

    job_id: int
    status: JobStatus
    value: Any
    error: str
    elapsed_s: float


class _State(Enum):
    STARTING = "starting"  # spawned, initializer not yet finished
    IDLE = "idle"
    BUSY = "busy"
    BROKEN = "broken"  # failed to start; the slot is retired and holds no process


@dataclass(eq=False)  # compared by identity: a replaced worker is a different worker
class _Worker:
    process: BaseProcess
    conn: Connection
    spawned_ns: int
    state: _State = _State.STARTING
    job_id: int | None = None
    # Its job was ended `timeout` while it ran: replaced at this time unless it is back first.
    hung_at_ns: int | None = None
    failure: str = ""
    stopped: bool = False  # its process has been reaped and closed


@dataclass
class _Job:
    handle: JobHandle
    payload: bytes
    worker_slot: int | None = None
    result: JobResult | None = None


@dataclass
class PoolStats:
    """Counters for telemetry: how often the pool had to replace a worker or retire a slot, and
    how often a worker whose job timed out came back within the hang grace (late, not hung)."""

    replaced: int = 0
    start_failures: int = 0
    late_back: int = 0


def _worker_main(
    conn: Connection,
    initializer: Callable[..., object] | None,
    init_args: tuple[Any, ...],
) -> None:
    """The worker's loop: run the initializer once, then serve jobs until told to stop.

    Runs in the spawned child. Every reply is pickled whole before it is written (that is what
    `Connection.send` does), so a result that cannot be pickled is reported as an error instead
    of leaving half a message in the pipe.
    """
    # Ctrl-C reaches the whole process group; the parent decides when workers stop, so a
    # stray SIGINT must not kill a worker mid-job with a KeyboardInterrupt.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        state = initializer(*init_args) if initializer is not None else None
    except BaseException:
        conn.send((_INIT_ERROR, traceback.format_exc()))
        return
    conn.send((_READY, os.getpid()))
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):
            return  # the parent has gone: nobody to serve
        if message is None:
            return  # the stop message
        job_id, payload = message
        try:
            # Unpickle here, inside the try, so a function the child cannot import is reported
            # against its job instead of killing the worker.
            fn, args = ForkingPickler.loads(payload)
            reply = (_RESULT, job_id, True, fn(state, *args))
        except Exception:
            reply = (_RESULT, job_id, False, traceback.format_exc())
        try:
            conn.send(reply)
        except Exception:
            conn.send((_RESULT, job_id, False, traceback.format_exc()))


def _exit_text(process: BaseProcess) -> str:
    code = process.exitcode
    if code is not None and code < 0:
        with contextlib.suppress(ValueError):
            return f"killed by {signal.Signals(-code).name}"
    return f"exit code {code}"


class WorkerPool:
    """`size` spawned workers, each warmed up by `initializer(*init_args)`, serving jobs.

    Construction spawns the workers and returns at once; `warm_up()` waits until all are ready.
    Jobs may be submitted before that; they queue until a worker is ready. Use as a context
    manager, or call `close()`: either way every worker is stopped and joined.

    clock_ns: the monotonic clock the deadlines are read on (injectable for tests).
    stop_timeout_s: how long `close()` lets workers finish after the stop message before it
        terminates them.
    kill_grace_s: how long a terminated worker gets to exit before it is killed.
    hang_grace_s: how long past its job's timeout a busy worker may take to come back before
        it is taken for hung and replaced (0: replaced at the timeout).
    respawn_nice: how much nicer than this process a replacement worker runs (0-19).
    """

    def __init__(
        self,
        size: int,
        initializer: Callable[..., object] | None,
        init_args: tuple[Any, ...] = (),
        *,
        start_timeout_s: float,
        stop_timeout_s: float = 2.0,
        kill_grace_s: float = 1.0,
        hang_grace_s: float = 1.0,
        respawn_nice: int = 0,
        clock_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        if size < 1:
            raise ValueError(f"pool size must be at least 1, got {size}")
        if start_timeout_s <= 0:
            raise ValueError(f"start_timeout_s must be positive, got {start_timeout_s}")
        if not hang_grace_s >= 0:
            raise ValueError(f"hang_grace_s must be >= 0, got {hang_grace_s}")
        if not 0 <= respawn_nice <= 19:
            raise ValueError(f"respawn_nice must be 0-19, got {respawn_nice}")
        self._ctx = multiprocessing.get_context("spawn")
        self._initializer = initializer
        self._init_args = init_args
        self._start_timeout_ns = int(start_timeout_s * _NS_PER_S)
        self._stop_timeout_s = stop_timeout_s
        self._kill_grace_s = kill_grace_s
        self._hang_grace_ns = int(hang_grace_s * _NS_PER_S)
        self._respawn_nice = respawn_nice
        self._clock_ns = clock_ns
        self._jobs: dict[int, _Job] = {}
        self._queue: deque[int] = deque()
        self._next_job_id = 0
        self._closed = False
        self.stats = PoolStats()
        self._workers: list[_Worker] = []
        try:
            for _ in range(size):
                self._workers.append(self._spawn())
        except BaseException:
            self.close()
            raise

    # ---------------------------------------------------------------- public API

    @property
    def size(self) -> int:
        """The number of worker slots (retired ones included)."""
        return len(self._workers)

    @property
    def capacity(self) -> int:
        """The number of slots with a worker (starting, idle or busy): `size` minus the slots
        retired because a worker failed to start. Below `size` the pool is degraded."""
        return sum(w.state is not _State.BROKEN for w in self._workers)

    def worker_pids(self) -> list[int]:
        """The pids of the current worker processes (for health checks and tests)."""
        return [w.process.pid for w in self._workers if not w.stopped and w.process.pid]

    def warm_up(self) -> None:
        """Wait until every worker has run its initializer and reported ready.

        Raises PoolStartError (and closes the pool) if an initializer raised, a worker died,
        or a worker was not ready `start_timeout_s` after it was spawned.
        """
        self._check_open()
        while True:
            broken = [w for w in self._workers if w.state is _State.BROKEN]
            if broken:
                reason = broken[0].failure
                self.close()
                raise PoolStartError(
                    f"{len(broken)} of {self.size} workers failed to start: {reason}"
                )
            if all(w.state in (_State.IDLE, _State.BUSY) for w in self._workers):
                return
            self._pump(None)

    def submit(self, fn: Callable[..., object], *args: Any, deadline_s: float) -> JobHandle:
        """Queue `fn(state, *args)` to run on the next free worker, due `deadline_s` from now.

        fn and args are pickled here, so a lambda or other unpicklable job fails at once in the
        caller (as a pickling error) rather than later inside the pool.
        """
        self._check_open()
        if deadline_s <= 0:
            raise ValueError(f"deadline_s must be positive, got {deadline_s}")
        payload = bytes(ForkingPickler.dumps((fn, args)))
        now = self._clock_ns()
        handle = JobHandle(self._next_job_id, now, now + int(deadline_s * _NS_PER_S))
        self._next_job_id += 1
        self._jobs[handle.job_id] = _Job(handle, payload)
        self._queue.append(handle.job_id)
        self._dispatch()
        return handle

    def gather(self, handles: Sequence[JobHandle], overall_deadline_s: float) -> list[JobResult]:
        """Wait for the jobs and return their results in the order of `handles`.

        Never waits past `overall_deadline_s` from now: a job still queued or running then ends
        `timeout` (a running one's worker is replaced unless it is back within the hang
        grace). Each result is handed out once.
        """
        self._check_open()
        ids = [h.job_id for h in handles]
        if len(set(ids)) != len(ids):
            raise ValueError(f"a job may be gathered once; duplicated ids in {ids}")
        unknown = [i for i in ids if i not in self._jobs]
        if unknown:
            raise KeyError(f"unknown or already gathered job ids: {unknown}")
        until_ns = self._clock_ns() + int(overall_deadline_s * _NS_PER_S)
        while True:
            pending = [h for h in handles if self._jobs[h.job_id].result is None]
            if not pending:
                break
            if self._clock_ns() >= until_ns:
                for h in pending:
                    self._time_out(self._jobs[h.job_id], "the gather's overall deadline passed")
                break
            self._pump(until_ns)
        results = []
        for h in handles:
            result = self._jobs.pop(h.job_id).result
            assert result is not None
            results.append(result)
        return results

    def close(self) -> None:
        """Stop every worker and join it: a stop message, then terminate and kill if need be.

        Safe to call more than once and after any error. Jobs not yet gathered are dropped.
        """
        if self._closed:
            return
        self._closed = True
        for w in self._workers:
            if w.hung_at_ns is not None:
                self._stop_process(w)  # its job was given up on: nothing to wait for
            if not w.stopped:
                with contextlib.suppress(OSError, ValueError):
                    w.conn.send(None)
        # One shared deadline, so closing n busy workers takes stop_timeout_s, not n times it.
        stop_by = time.monotonic() + self._stop_timeout_s
        for w in self._workers:
            if not w.stopped:
                w.process.join(max(0.0, stop_by - time.monotonic()))
        for w in self._workers:
            self._stop_process(w)
        self._jobs.clear()
        self._queue.clear()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # ---------------------------------------------------------------- workers

    def _spawn(self, nice: int = 0) -> _Worker:
        """A new worker process, `nice` nicer than this one."""
        parent_conn, child_conn = self._ctx.Pipe(duplex=True)
        process = self._ctx.Process(
            target=_worker_main,
            args=(child_conn, self._initializer, self._init_args),
            name="graspd-planning-worker",
            # daemon: if the owner dies without close(), multiprocessing's exit handler still
            # terminates the workers instead of leaving them orphaned.
            daemon=True,
        )
        try:
            process.start()
            if nice and process.pid is not None:
                # Set from here, at once: the child's imports come before any code of ours
                # runs in it (unpickling the initializer imports its module).
                with contextlib.suppress(OSError):
                    mine = os.getpriority(os.PRIO_PROCESS, 0)
                    os.setpriority(os.PRIO_PROCESS, process.pid, min(mine + nice, 19))
        except BaseException:
            parent_conn.close()
            raise
        finally:
            # The child holds its own copy now; closing ours lets the parent see EOF when the
            # child dies.
            child_conn.close()
        return _Worker(process, parent_conn, self._clock_ns())

    def _stop_process(self, w: _Worker) -> None:
        """Terminate, then kill, then join: whatever the worker is doing, it is gone after."""
        if w.stopped:
            return
        w.stopped = True
        if w.process.is_alive():
            w.process.terminate()
            w.process.join(self._kill_grace_s)
        if w.process.is_alive():
            w.process.kill()
            w.process.join(self._kill_grace_s)
        w.process.join(0)  # reaps it if it has exited and was never joined
        w.conn.close()
        with contextlib.suppress(ValueError):
            w.process.close()  # frees the sentinel; raises only if somehow still running

    def _replace(self, slot: int) -> None:
        """Stop the worker in `slot` and spawn a fresh one there: the pool keeps its size."""
        self._stop_process(self._workers[slot])
        self._workers[slot] = self._spawn(self._respawn_nice)
        self.stats.replaced += 1

    def _retire(self, slot: int, reason: str) -> None:
        """A worker failed to start. Its slot is retired, not respawned: an initializer that
        fails once will most likely fail again, and respawning it would spin."""
        w = self._workers[slot]
        self._stop_process(w)
        w.state = _State.BROKEN
        w.failure = reason
        self.stats.start_failures += 1

    # ---------------------------------------------------------------- jobs

    def _finish(self, job: _Job, status: JobStatus, value: Any, error: str) -> None:
        elapsed_s = (self._clock_ns() - job.handle.submitted_ns) / _NS_PER_S
        job.result = JobResult(job.handle.job_id, status, value, error, elapsed_s)
        job.worker_slot = None

    def _time_out(self, job: _Job, reason: str) -> None:
        if job.worker_slot is None:
            with contextlib.suppress(ValueError):
                self._queue.remove(job.handle.job_id)
            self._finish(job, "timeout", None, f"{reason} while the job was queued")
            return
        slot = job.worker_slot
        w = self._workers[slot]
        if self._hang_grace_ns == 0:
            self._finish(
                job, "timeout", None, f"{reason}; worker pid {w.process.pid} killed and replaced"
            )
            self._replace(slot)
            return
        grace_s = self._hang_grace_ns / _NS_PER_S
        self._finish(
            job,
            "timeout",
            None,
            f"{reason}; worker pid {w.process.pid} is replaced unless back in {grace_s:g} s",
        )
        w.hung_at_ns = self._clock_ns() + self._hang_grace_ns

    def poll(self) -> None:
        """Do the pool's work without waiting: read what workers sent, replace the dead and
        the hung (past their grace). For an owner that waits on something else between
        gathers: a hung worker is otherwise replaced only inside the next gather."""
        self._check_open()
        self._pump(self._clock_ns())

    def _dispatch(self) -> None:
        """Hand queued jobs to idle workers, oldest first. A late worker that is back already
        is read first, so that it takes a job now rather than at the next wait."""
        for slot, w in enumerate(self._workers):
            if w.hung_at_ns is not None and w.state is _State.BUSY:
                with contextlib.suppress(OSError, EOFError):
                    if w.conn.poll():
                        self._service(slot)
        for slot, w in enumerate(self._workers):
            if not self._queue:
                return
            if w.state is not _State.IDLE:
                continue
            job = self._jobs[self._queue.popleft()]
            try:
                w.conn.send((job.handle.job_id, job.payload))
            except OSError:
                # The worker died since its last message; put the job back. The next wait sees
                # its sentinel, and `_service` replaces it.
                self._queue.appendleft(job.handle.job_id)
                continue
            w.state = _State.BUSY
            w.job_id = job.handle.job_id
            job.worker_slot = slot

    def _pump(self, until_ns: int | None) -> None:
        """One round: dispatch, wait for messages, deaths or the next deadline, act on them."""
        self._dispatch()
        now = self._clock_ns()
        wake_ns = [j.handle.deadline_ns for j in self._jobs.values() if j.result is None]
        wake_ns += [
            w.spawned_ns + self._start_timeout_ns
            for w in self._workers
            if w.state is _State.STARTING
        ]
        wake_ns += [w.hung_at_ns for w in self._workers if w.hung_at_ns is not None]
        if until_ns is not None:
            wake_ns.append(until_ns)
        timeout_s = min([_MAX_WAIT_S, *((t - now) / _NS_PER_S for t in wake_ns)])
        live = [w for w in self._workers if w.state is not _State.BROKEN]
        if live:
            waitables: list[Any] = [w.conn for w in live] + [w.process.sentinel for w in live]
            ready = set(wait(waitables, max(0.0, timeout_s)))
            for slot, w in enumerate(self._workers):
                if w in live and (w.conn in ready or w.process.sentinel in ready):
                    self._service(slot)
        self._expire()
        self._fail_if_no_workers()
        self._dispatch()

    def _service(self, slot: int) -> None:
        """Read what worker `slot` has sent; if it has died, fail its job and replace it.

        Messages are drained before death is declared, so a result written just before the
        worker exited still counts.
        """
        w = self._workers[slot]
        dead = False
        try:
            while w.conn.poll():
                self._on_message(slot, w.conn.recv())
                if w.stopped:
                    return  # the message retired it: nothing more to read or replace
        except (EOFError, OSError):
            dead = True
        if not dead and w.process.is_alive():
            return
        w.process.join(self._kill_grace_s)
        why = _exit_text(w.process)
        if w.state is _State.STARTING:
            self._retire(slot, f"worker pid {w.process.pid} died before it was ready ({why})")
            return
        if w.state is _State.BUSY and w.job_id is not None:
            job = self._jobs.get(w.job_id)
            if job is not None and job.result is None:
                self._finish(job, "crashed", None, f"worker pid {w.process.pid} died ({why})")
        self._replace(slot)

    def _on_message(self, slot: int, message: tuple[Any, ...]) -> None:
        w = self._workers[slot]
        tag = message[0]
        if tag == _READY:
            w.state = _State.IDLE
        elif tag == _INIT_ERROR:
            self._retire(slot, f"the initializer raised:\n{message[1]}")
        elif tag == _RESULT:
            _, job_id, ok, payload = message
            job = self._jobs.get(job_id)
            if job is not None and job.result is None:
                if ok:
                    self._finish(job, "ok", payload, "")
                else:
                    self._finish(job, "error", None, payload)
            w.state = _State.IDLE
            w.job_id = None
            if w.hung_at_ns is not None:  # a late worker is back: not hung
                w.hung_at_ns = None
                self.stats.late_back += 1

    def _expire(self) -> None:
        """Time out jobs past their deadline, replace the workers hung past their grace, and
        retire workers that never became ready."""
        now = self._clock_ns()
        for job in list(self._jobs.values()):
            if job.result is None and now >= job.handle.deadline_ns:
                self._time_out(job, "the job's deadline passed")
        for slot, w in enumerate(self._workers):
            if w.hung_at_ns is not None and now >= w.hung_at_ns:
                self._replace(slot)
        for slot, w in enumerate(self._workers):
            if w.state is _State.STARTING and now >= w.spawned_ns + self._start_timeout_ns:
                self._retire(slot, f"worker pid {w.process.pid} was not ready in time")

    def _fail_if_no_workers(self) -> None:
        """With every slot retired nothing will ever run the queue: fail it now, not at the
        deadline, so the caller reaches its fallback at once."""
        if self._queue and all(w.state is _State.BROKEN for w in self._workers):
            reason = self._workers[0].failure
            while self._queue:
                job = self._jobs[self._queue.popleft()]
                self._finish(job, "crashed", None, f"no worker left to run the job: {reason}")

    def _check_open(self) -> None:
        if self._closed:
            raise PoolClosedError("the worker pool is closed")
