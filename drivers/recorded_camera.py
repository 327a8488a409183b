"""A camera that plays back recorded frame directories, so perception and the daemon can run on
real or simulated recordings without a device."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from drivers.frame_dir import REQUIRED_FILES, FrameDirError, _read_frame_dir, is_frame_dir
from drivers.interfaces import Camera, DeviceError
from drivers.types import RGBDFrame


class RecordedCamera(Camera):
    """Plays the frame directories under `folder` in sorted name order (plain string order, so
    recorders should zero-pad: frame_0002 before frame_0010), or `folder` itself when it is a
    frame directory. Each frame is read from disk when it is played, so a long recording costs
    no memory and every `read()` returns fresh arrays a caller may modify.

    `stamp_ns` is the monotonic time of the read, as for a live camera; the recorded stamp, when
    the frame has one, is kept in `meta["recorded_stamp_ns"]`. With `rate_hz`, reads are paced
    to that rate (a read blocks until its frame is due); without it, frames come as fast as they
    are read. `clock` and `sleep` are injectable so tests can pace without waiting."""

    def __init__(
        self,
        folder: Path,
        *,
        loop: bool = False,
        rate_hz: float | None = None,
        clock: Callable[[], int] = time.monotonic_ns,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        folder = Path(folder)
        if rate_hz is not None and not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be positive and finite (or None), got {rate_hz!r}")
        self._paths = _frame_dirs(folder)
        # Fail at start-up, not mid-run, when the recording is unusable: read the first frame
        # fully and require every other directory to hold the files a frame needs.
        _read_frame_dir(self._paths[0])
        for path in self._paths[1:]:
            for name in REQUIRED_FILES:
                if not (path / name).is_file():
                    raise FrameDirError(path / name, "missing from this recorded frame")
        self._folder = folder
        self._loop = loop
        self._period_ns = None if rate_hz is None else round(1e9 / rate_hz)
        self._clock = clock
        self._sleep = sleep
        self._next = 0  # index of the next frame to play
        self._played = 0
        self._due_ns: int | None = None  # when the next paced frame is due
        self._closed = False

    @property
    def frames_total(self) -> int:
        """The number of frames in the recording (one pass)."""
        return len(self._paths)

    def read(self) -> RGBDFrame:
        if self._closed:
            raise DeviceError(f"recorded camera {self._folder} is closed")
        if self._next >= len(self._paths):
            if not self._loop:
                raise DeviceError(f"recording ended after {self._played} frames ({self._folder})")
            self._next = 0
        path = self._paths[self._next]
        try:
            record, recorded_stamp_ns = _read_frame_dir(path)
        except FrameDirError as e:
            # A frame that cannot be read mid-run is a lost camera to the daemon: hold the grip.
            raise DeviceError(f"recorded frame unreadable: {e}") from e
        self._next += 1
        self._played += 1
        # Decode first, then wait: the frame is handed over on time, not late by the decode.
        self._pace()
        meta = dict(record.frame.meta)
        if recorded_stamp_ns is not None:
            meta["recorded_stamp_ns"] = str(recorded_stamp_ns)
        return replace(record.frame, stamp_ns=self._clock(), meta=meta)

    def close(self) -> None:
        self._closed = True

    def _pace(self) -> None:
        if self._period_ns is None:
            return
        now = self._clock()
        if self._due_ns is not None and now < self._due_ns:
            self._sleep((self._due_ns - now) / 1e9)
            now = self._clock()
        # Keep a fixed schedule while on time (no drift from sleep overshoot); after a stall of
        # more than a period, restart the schedule from now instead of bursting to catch up.
        if self._due_ns is None or now - self._due_ns >= self._period_ns:
            self._due_ns = now
        self._due_ns += self._period_ns


def _frame_dirs(folder: Path) -> list[Path]:
    if not folder.is_dir():
        raise FrameDirError(
            folder, "no such recording folder" if not folder.exists() else "not a directory"
        )
    if is_frame_dir(folder):
        return [folder]
    # Subfolders holding none of a frame's files (plots, notes) are not frames and are skipped.
    paths = sorted((p for p in folder.iterdir() if is_frame_dir(p)), key=lambda p: p.name)
    if not paths:
        raise FrameDirError(
            folder,
            "no frame directories in this folder (each needs color.png, depth.png, camera.json)",
        )
    return paths
