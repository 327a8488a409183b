"""`graspd bench grasp`: the evaluation's matrix of trials (docs/evaluation.md).

- Table 1: the cylinder and the block seen from the front, wrist-adjacent and top cameras,
  the wrist fixed, noise-free and with the depth noise model; each object set down by the
  seeded person within 1 cm of the nominal grasp centre at a yaw within +/- 15 degrees.
- Table 2: the paper's experiment: the fixed camera, the cylinder at random lateral and depth
  offsets within `eval.offset_range_m` (0.12 m) of the nominal grasp centre, so the wrist is
  planned, with noise (a real camera's run); and the same lifting `eval.heavy_mass_kg`.
- Extended: further objects (catalogue shapes, pybullet_data's meshes, a sample of
  random_urdfs) and clutter of 2-3 objects, with noise.

Trials run in spawned processes (`eval.workers`, 0 = one per core), each lock-step
(`service.eval.trial`). Every finished trial is appended to DIR/trials.jsonl at once, so an
interrupted run resumes where it stopped; the first trial of each cell also draws its
perceived frame (DIR/frames/). Seeded: the same command gives the same trials.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import sys
import time
import traceback
from collections import Counter, deque
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from config import GraspdSettings
from service.eval.trial import TrialSpec

TABLE1_OBJECTS = ("cylinder", "block")
TABLE1_CAMERAS = ("front", "wrist", "top")
# The extended set beyond the paper's two objects (noise on): the catalogue's other shapes,
# pybullet_data's two small primitives, random_urdfs stood on end, and meshes (the bunny,
# random_urdfs). Of pybullet_data's 1095 URDFs as they load, only cube_small and sphere_small
# are sizes a hand closes around that stay put on a table (a survey, docs/evaluation.md); nine
# random_urdfs bars do when stood on end; the meshes are scaled, each to 3.5-6.5 cm wide and
# 5-13 cm tall as it settles, checked at three yaws.
EXTENDED_OBJECTS: tuple[str, ...] = (
    "sphere",
    "cube",
    "can",
    "slim_cylinder",
    "tall_box",
    "wide_block",
    "cube_small.urdf",
    "sphere_small.urdf",
    # random_urdfs bars 3-4 cm across and 12-15 cm long, stood on end (their own axis up):
    "random_urdfs/104/104.urdf^+y",
    "random_urdfs/133/133.urdf^-y",
    "random_urdfs/166/166.urdf^-y",
    "random_urdfs/604/604.urdf^+y",
    "random_urdfs/606/606.urdf^+y",
    "random_urdfs/641/641.urdf^+y",
    "random_urdfs/778/778.urdf^+y",
    "random_urdfs/876/876.urdf^+y",
    "random_urdfs/898/898.urdf^+y",
    # Meshes scaled to 3.5-6.5 cm wide and 5-13 cm tall as they come to rest, at any yaw:
    "bunny.obj@0.039",
    "random_urdfs/004/004.obj@0.00791",
    "random_urdfs/389/389.obj@0.00853",
    "random_urdfs/394/394.obj@0.00903",
    "random_urdfs/629/629.obj@0.00846",
    "random_urdfs/642/642.obj@0.00872",
    "random_urdfs/882/882.obj@0.00876",
)
CLUTTER_TARGETS = ("cylinder", "block")
_MAX_DEATHS_PER_TRIAL = 2


@dataclass(frozen=True)
class Cell:
    """A row of the report: `trials` trials of `spec`, seeds 0..trials-1."""

    name: str
    table: str  # "table1", "table2", "extended", "clutter"
    spec: TrialSpec
    trials: int

    def specs(self) -> list[TrialSpec]:
        return [replace(self.spec, seed=k) for k in range(self.trials)]


def cells(
    settings: GraspdSettings,
    table1_trials: int = 50,
    table2_trials: int = 20,
    noisy_trials: int | None = None,
    extended_trials: int = 5,
    extended_objects: Sequence[str] = EXTENDED_OBJECTS,
    clutter_trials: int = 10,
) -> list[Cell]:
    e = settings.eval
    out: list[Cell] = []
    for noise in ("none", "realsense"):
        for obj in TABLE1_OBJECTS:
            for cam in TABLE1_CAMERAS:
                spec = TrialSpec(obj, cam, offset_range_m=0.01, yaw_range_deg=15.0, noise=noise)
                n = table1_trials if noise == "none" or noisy_trials is None else noisy_trials
                out.append(Cell(f"{obj}/{cam}/{noise}", "table1", spec, n))
    t2 = TrialSpec(
        "cylinder", "fixed", offset_range_m=e.offset_range_m, noise="realsense", wrist="planned"
    )
    out.append(Cell("cylinder/fixed/offsets", "table2", t2, table2_trials))
    heavy = replace(t2, mass_kg=e.heavy_mass_kg)
    out.append(
        Cell(f"cylinder/fixed/offsets/{e.heavy_mass_kg:g}kg", "table2", heavy, table2_trials)
    )
    for obj in extended_objects:
        spec = TrialSpec(obj, "front", offset_range_m=0.01, yaw_range_deg=180.0, noise="realsense")
        out.append(Cell(f"{obj}/front/realsense", "extended", spec, extended_trials))
    for obj in CLUTTER_TARGETS:
        for k in (2, 3):
            spec = TrialSpec(
                obj, "front", offset_range_m=0.01, yaw_range_deg=15.0, noise="realsense", clutter=k
            )
            out.append(Cell(f"{obj}/front/clutter{k}", "clutter", spec, clutter_trials))
    return out


def trial_key(cell: str, seed: int) -> str:
    return f"{cell}#{seed}"


def load_done(path: Path) -> dict[str, dict[str, Any]]:
    """The finished trials of an earlier (interrupted) run, by key; a torn last line (the run
    was killed mid-write) is ignored."""
    done: dict[str, dict[str, Any]] = {}
    if not path.is_file():
        return done
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(row, dict) and "key" in row:
            done[row["key"]] = row
    return done


# --- the worker process ----------------------------------------------------------------------

_SETTINGS: GraspdSettings | None = None


def _init(config: str | None, overrides: tuple[str, ...]) -> None:
    global _SETTINGS
    from config import load_settings

    _SETTINGS = load_settings(config, overrides)


def _run_one(cell: str, table: str, spec: dict[str, Any], frames_dir: str | None) -> dict[str, Any]:
    from service.eval.trial import TrialSpec, run_trial

    settings = _SETTINGS
    assert settings is not None
    ts = TrialSpec(**spec)
    t0 = time.perf_counter()
    try:
        result, kept = run_trial(settings, ts, keep_frames=frames_dir is not None)
    except Exception as exc:  # a trial that cannot run is recorded, not fatal to the matrix
        text = "".join(traceback.format_exception_only(type(exc), exc)).strip()
        return {
            "key": trial_key(cell, ts.seed),
            "cell": cell,
            "table": table,
            "spec": spec,
            "success": False,
            "failure": "error",
            "grade": "none",
            "detail": text,
            "wall_s": time.perf_counter() - t0,
        }
    row = {"key": trial_key(cell, ts.seed), "cell": cell, "table": table, **result.as_dict()}
    if frames_dir is not None and kept:
        from service.eval.pictures import example_frame

        name = cell.replace("/", "_").replace(".", "_") + ".png"
        path = Path(frames_dir) / name
        try:
            example_frame(kept[0], row, path)
            row["example_frame"] = f"frames/{name}"
        except Exception as exc:  # a picture never costs the trial
            row["example_frame_error"] = f"{type(exc).__name__}: {exc}"
    return row


# --- the parent ------------------------------------------------------------------------------


class Progress:
    """A one-line progress bar with an ETA on a terminal; a line every 5 % otherwise."""

    def __init__(self, total: int, already: int, stream=sys.stderr) -> None:
        self.total, self.done, self.start_done = total, already, already
        self.t0 = time.monotonic()
        self.stream = stream
        self.tty = stream.isatty()
        self._last_pct = -1

    def update(self, label: str, failed: int) -> None:
        self.done += 1
        ran = self.done - self.start_done
        rate = ran / max(1e-9, time.monotonic() - self.t0)
        left = (self.total - self.done) / rate if rate > 0 else float("nan")
        pct = 100 * self.done / max(1, self.total)
        eta = f"{int(left // 60)}m{int(left % 60):02d}s" if left == left else "?"
        text = f"{self.done}/{self.total} {pct:5.1f} % ETA {eta}, {failed} failed; {label}"
        if self.tty:
            width = 30
            filled = int(width * self.done / max(1, self.total))
            bar = "#" * filled + "." * (width - filled)
            self.stream.write(f"\r[{bar}] {text[:100]:<100}")
            self.stream.flush()
        elif int(pct // 5) != self._last_pct:
            self._last_pct = int(pct // 5)
            print(text, file=self.stream, flush=True)

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


def settings_digest(settings: GraspdSettings) -> str:
    """A short fingerprint of the settings a trial ran with: a resumed run re-runs the trials
    that ran under other settings (another --config or --set), rather than mix them in."""
    text = repr(dataclasses.replace(settings, source=""))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _still_valid(row: dict[str, Any] | None, spec: TrialSpec, digest: str) -> bool:
    return (
        row is not None
        and row.get("spec") == json.loads(json.dumps(asdict(spec)))
        and row.get("settings") == digest
    )


def run_matrix(
    settings: GraspdSettings,
    cell_list: Iterable[Cell],
    out_dir: Path,
    *,
    config: str | None = None,
    overrides: Sequence[str] = (),
    workers: int | None = None,
    progress: bool = True,
    trial_fn: Callable[..., dict[str, Any]] | None = None,
) -> list[dict[str, Any]]:
    """Run every trial of the cells not already in out_dir/trials.jsonl (with the same spec
    and settings); return all rows of the cells (earlier ones included), in cell order.

    At most one trial per worker is in flight, so a trial starts when it is submitted. A
    worker that dies (pybullet crashed) or hangs (its trial has run `eval.trial_stall_s`)
    takes the pool down, and the trials in flight run again in a fresh pool. A trial whose
    worker hung, or under which workers died, twice is recorded as `worker_died`; the trials
    that merely shared the pool with a hung one are not charged. `trial_fn` runs one trial in
    a worker (tests stand in their own)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    frames_dir = out_dir / "frames"
    frames_dir.mkdir(exist_ok=True)
    path = out_dir / "trials.jsonl"
    done = load_done(path)
    digest = settings_digest(settings)
    cell_list = list(cell_list)
    todo: deque[tuple[str, str, dict[str, Any], str | None]] = deque()
    for cell in cell_list:
        for spec in cell.specs():
            if not _still_valid(done.get(trial_key(cell.name, spec.seed)), spec, digest):
                draw = str(frames_dir) if spec.seed == 0 else None
                todo.append((cell.name, cell.table, asdict(spec), draw))
    total = sum(c.trials for c in cell_list)
    n_workers = workers or settings.eval.workers or os.cpu_count() or 1
    bar = Progress(total, total - len(todo)) if progress else None
    failed = sum(
        1
        for c in cell_list
        for s in c.specs()
        if not done.get(trial_key(c.name, s.seed), {}).get("success", True)
    )
    import multiprocessing

    # Before the workers exist (numpy's BLAS reads it when it loads): one thread per trial, so
    # that the parallel trials do not oversubscribe the cores.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    ctx = multiprocessing.get_context("spawn")
    deaths: Counter[str] = Counter()
    run_one = trial_fn or _run_one
    stall_s = settings.eval.trial_stall_s

    def record(row: dict[str, Any], sink) -> None:
        nonlocal failed
        row["settings"] = digest
        text = json.dumps(row)
        sink.write(text + "\n")
        sink.flush()
        done[row["key"]] = json.loads(text)  # as a resumed run will read it back
        failed += 0 if row.get("success") else 1
        if bar is not None:
            verdict = "ok" if row.get("success") else row.get("failure")
            bar.update(f"{row['key']}: {verdict}", failed)

    with path.open("a") as sink:
        while todo:
            in_flight: dict[Any, tuple[str, str, dict[str, Any], str | None]] = {}
            started: dict[Any, float] = {}
            pool = ProcessPoolExecutor(
                n_workers, mp_context=ctx, initializer=_init, initargs=(config, tuple(overrides))
            )
            try:
                while todo or in_flight:
                    while todo and len(in_flight) < n_workers:
                        job = todo.popleft()
                        fut = pool.submit(run_one, *job)
                        in_flight[fut], started[fut] = job, time.monotonic()
                    # Each trial has its own deadline: the other workers finishing theirs
                    # must not hide one that hangs.
                    due = min(started[f] for f in in_flight) + stall_s
                    finished, _ = wait(
                        in_flight,
                        timeout=max(due - time.monotonic(), 0.0),
                        return_when=FIRST_COMPLETED,
                    )
                    if not finished:
                        now = time.monotonic()
                        hung = {f for f in in_flight if now - started[f] >= stall_s}
                        if hung:
                            _kill_workers(pool)  # the pool breaks, handled below
                            raise _TrialsHung(hung)
                    for fut in finished:
                        row = fut.result()  # BrokenProcessPool when its worker died
                        in_flight.pop(fut)
                        started.pop(fut)
                        record(row, sink)
            except BrokenProcessPool as exc:
                hung = exc.futures if isinstance(exc, _TrialsHung) else None
                if hung is None:
                    what = "a worker died"
                else:
                    what = ", ".join(
                        f"{trial_key(j[0], int(j[2]['seed']))} ran {stall_s:g} s (hung)"
                        for f, j in in_flight.items()
                        if f in hung
                    )
                print(f"graspd bench grasp: {what}; restarting the pool", file=sys.stderr)
                for fut, job in in_flight.items():
                    if fut.done() and not fut.cancelled() and fut.exception() is None:
                        record(fut.result(), sink)  # it finished before the pool broke
                        continue
                    key = trial_key(job[0], int(job[2]["seed"]))
                    if hung is None or fut in hung:  # a death is charged to all it may be
                        deaths[key] += 1
                    if deaths[key] >= _MAX_DEATHS_PER_TRIAL:
                        record(_died_row(job, deaths[key]), sink)
                    else:
                        todo.appendleft(job)
            finally:
                pool.shutdown(wait=False, cancel_futures=True)
    if bar is not None:
        bar.close()
    return [
        done[trial_key(c.name, s.seed)]
        for c in cell_list
        for s in c.specs()
        if trial_key(c.name, s.seed) in done
    ]


class _TrialsHung(BrokenProcessPool):
    """The pool was taken down because these trials (futures) ran past their deadline."""

    def __init__(self, futures: set[Any]) -> None:
        super().__init__(f"{len(futures)} trial(s) ran past eval.trial_stall_s")
        self.futures = futures


def _kill_workers(pool: ProcessPoolExecutor) -> None:
    # The executor has no public way to stop a worker stuck inside a task.
    for proc in list(getattr(pool, "_processes", {}).values()):
        with contextlib.suppress(Exception):
            proc.kill()


def _died_row(job: tuple[str, str, dict[str, Any], str | None], times: int) -> dict[str, Any]:
    cell, table, spec, _ = job
    return {
        "key": trial_key(cell, int(spec["seed"])),
        "cell": cell,
        "table": table,
        "spec": spec,
        "success": False,
        "failure": "worker_died",
        "grade": "none",
        "detail": f"the worker process died or hung under this trial {times} times",
    }
