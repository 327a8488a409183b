"""Worker processes the daemon owns, each on its own duplex pipe, watched from asyncio.

A `Child` is one spawned process (the `spawn` start method: zenoh and the native libraries
break under fork) running `target(conn, *args)`. Messages from it arrive on the asyncio loop
(the pipe's file descriptor is watched with `add_reader`; nothing blocks), each stamping
`last_heard_ns`, which is how a hung child is told from a busy one. The daemon decides what a
death or a silence means; this module only starts, stops, kills and reports.

Sending never blocks the asyncio loop: a child that stops reading (hung, or frozen) would
fill the pipe's buffer with a scene or two and block the writer, so messages go through a
queue that a sender thread drains into the pipe.

A child that loses its parent (the pipe's far end closes) exits by itself: workers must treat
EOF on their pipe as "stop".
"""

from __future__ import annotations

import asyncio
import contextlib
import multiprocessing
import queue
import threading
import time
from collections.abc import Callable
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from typing import Any

_SPAWN = multiprocessing.get_context("spawn")


class Child:
    def __init__(
        self,
        name: str,
        target: Callable[..., None],
        args: tuple[Any, ...],
        on_message: Callable[[tuple[Any, ...]], None],
        on_exit: Callable[[str], None],
    ) -> None:
        self.name = name
        self._target = target
        self.args = args  # what the next start() passes (the daemon updates it on SIGHUP)
        self._on_message = on_message
        self._on_exit = on_exit
        self._proc: BaseProcess | None = None
        self._conn: Connection | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._outbox: queue.SimpleQueue | None = None
        self._lock = threading.Lock()  # _detach runs on the loop and on a stopping thread
        self._reading = False
        self.last_heard_ns = 0
        self.started_ns = 0
        self.starts = 0

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    @property
    def alive(self) -> bool:
        return self._proc is not None and self._proc.is_alive()

    def start(self) -> None:
        """Spawn the process (the old one, if any, must be stopped first)."""
        self._loop = asyncio.get_running_loop()
        parent, child = _SPAWN.Pipe(duplex=True)
        # Not daemonic: the planning process starts its own pool workers.
        proc = _SPAWN.Process(
            target=self._target, args=(child, *self.args), name=f"graspd-{self.name}"
        )
        proc.start()
        child.close()
        self._proc, self._conn = proc, parent
        self.started_ns = self.last_heard_ns = time.monotonic_ns()
        self.starts += 1
        self._loop.add_reader(parent.fileno(), self._readable)
        self._reading = True
        self._outbox = queue.SimpleQueue()
        threading.Thread(
            target=_drain, args=(self._outbox, parent), name=f"graspd-{self.name}-tx", daemon=True
        ).start()

    def send(self, message: tuple[Any, ...]) -> bool:
        """Queue a message for the child; False when it cannot be reached (not running)."""
        if self._conn is None or self._outbox is None:
            return False
        self._outbox.put(message)
        return True

    def _readable(self) -> None:
        conn = self._conn
        if conn is None:
            return
        try:
            while conn.poll():
                message = conn.recv()
                self.last_heard_ns = time.monotonic_ns()
                self._on_message(message)
        except (EOFError, OSError):
            self._detach()
            self._on_exit(self._exit_text())

    def stop_reading(self) -> None:
        """Stop watching the pipe (on the asyncio loop's thread only)."""
        with self._lock:
            conn, reading, self._reading = self._conn, self._reading, False
        if reading and conn is not None and self._loop is not None:
            with contextlib.suppress(Exception):
                self._loop.remove_reader(conn.fileno())

    def _detach(self) -> None:
        """Let go of the pipe, once, from whichever thread gets here first."""
        in_loop = self._loop is not None and _running_loop() is self._loop
        if in_loop:
            self.stop_reading()
        with self._lock:
            outbox, self._outbox = self._outbox, None
            conn, self._conn = self._conn, None
            reading = self._reading
        if outbox is not None:
            outbox.put(None)  # ends the sender thread
        if conn is not None and not reading:
            # (Off the loop the reader must have been removed first: see `stop`.)
            with contextlib.suppress(OSError):
                conn.close()

    def _exit_text(self) -> str:
        proc = self._proc
        if proc is None:
            return "not started"
        try:
            proc.join(0.2)
            code = proc.exitcode
        except ValueError:  # closed: it was stopped on purpose
            return "stopped"
        if code is None:
            return "its pipe closed, the process still runs"
        return f"exit code {code}" if code >= 0 else f"killed by signal {-code}"

    def kill(self, timeout_s: float = 2.0) -> str:
        """Terminate (SIGTERM), then SIGKILL if it does not go; how it ended."""
        self._detach()
        proc = self._proc
        if proc is None:
            return "not started"
        if proc.is_alive():
            proc.terminate()
            proc.join(min(timeout_s, 0.5))
            if proc.is_alive():
                proc.kill()
                proc.join(timeout_s)
        text = self._exit_text()
        with contextlib.suppress(ValueError):
            proc.close()
        self._proc = None
        return text

    async def stop(self, timeout_s: float) -> str:
        """Ask it to stop ("stop" message), wait (off the loop), then kill it if it has not."""
        proc = self._proc
        asked = proc is not None and proc.is_alive() and self.send(("stop",))
        self.stop_reading()  # its EOF is expected now: no exit report
        if asked:
            await asyncio.to_thread(proc.join, timeout_s)  # type: ignore[union-attr]
        return await asyncio.to_thread(self.kill, timeout_s)

    def silent_s(self, now_ns: int | None = None) -> float:
        return ((now_ns or time.monotonic_ns()) - self.last_heard_ns) / 1e9


def _drain(outbox: queue.SimpleQueue, conn: Connection) -> None:
    """The sender thread: pipe writes may block on a child that does not read."""
    while (message := outbox.get()) is not None:
        try:
            conn.send(message)
        except Exception:  # closed under it (OSError, or TypeError on a closed handle)
            return  # the child is gone or let go of; the reader side reports it


def _running_loop() -> asyncio.AbstractEventLoop | None:
    try:
        return asyncio.get_running_loop()
    except RuntimeError:
        return None
