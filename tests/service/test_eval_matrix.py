"""`graspd trial` and `graspd bench grasp` as a user runs them, the matrix's cells against the
protocols they claim, and a run that resumes: the finished trials are kept, only the rest run."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from config import load_settings
from service.eval import matrix
from service.eval.report import build_report
from service.eval.trial import TrialSpec
from sim.objects import resolve
from tests.service.cli_helpers import run

SETTINGS = load_settings(env={})


def test_the_cells_follow_the_papers_protocols() -> None:
    cells = matrix.cells(SETTINGS, table1_trials=50, noisy_trials=10)
    t1 = [c for c in cells if c.table == "table1"]
    assert {(c.spec.object, c.spec.camera, c.spec.noise) for c in t1} == {
        (o, cam, n)
        for o in ("cylinder", "block")
        for cam in ("front", "wrist", "top")
        for n in ("none", "realsense")
    }
    assert all(c.spec.wrist == "fixed" for c in t1)
    assert {c.trials for c in t1 if c.spec.noise == "none"} == {50}
    assert {c.trials for c in t1 if c.spec.noise == "realsense"} == {10}
    t2 = [c for c in cells if c.table == "table2"]
    assert len(t2) == 2 and all(c.trials == 20 for c in t2)
    for c in t2:  # the fixed camera, offsets within 0.12 m, the wrist planned, a real camera
        s = c.spec
        assert (s.camera, s.wrist, s.noise, s.offset_range_m) == (
            "fixed",
            "planned",
            "realsense",
            0.12,
        )
    assert sorted(c.spec.mass_kg for c in t2 if c.spec.mass_kg) == [0.5]
    ext = [c for c in cells if c.table == "extended"]
    assert len({c.spec.object for c in ext}) >= 20 and all(c.spec.noise == "realsense" for c in ext)
    for c in ext:
        resolve(c.spec.object)  # every one loads
    assert {c.spec.clutter for c in cells if c.table == "clutter"} == {2, 3}
    # Seeds 0..n-1: the same command, the same trials.
    assert [s.seed for s in cells[0].specs()] == list(range(cells[0].trials))


def test_a_torn_last_line_is_ignored_when_resuming(tmp_path: Path) -> None:
    path = tmp_path / "trials.jsonl"
    path.write_text(json.dumps({"key": "a#0", "success": True}) + "\n" + '{"key": "a#1", "succ')
    assert set(matrix.load_done(path)) == {"a#0"}


def test_an_interrupted_run_resumes_with_only_the_missing_trials(tmp_path: Path) -> None:
    spec = TrialSpec("cylinder", "front", shake=False)
    cell = matrix.Cell("cyl", "table1", spec, trials=2)
    digest = matrix.settings_digest(SETTINGS)
    # Trial 0 "finished before the interruption" (a marker no real trial writes), under these
    # settings; trial 1 finished under other settings (another --set): it must run again.
    kept = {
        "key": "cyl#0",
        "cell": "cyl",
        "table": "table1",
        "spec": json.loads(json.dumps(dataclasses.asdict(cell.specs()[0]))),
        "settings": digest,
        "success": True,
        "marker": 1,
    }
    stale = {**kept, "key": "cyl#1", "spec": {**kept["spec"], "seed": 1}, "settings": "other"}
    (tmp_path / "trials.jsonl").write_text(json.dumps(kept) + "\n" + json.dumps(stale) + "\n")
    rows = matrix.run_matrix(SETTINGS, [cell], tmp_path, workers=1, progress=False)
    assert [r["key"] for r in rows] == ["cyl#0", "cyl#1"]
    assert rows[0] == kept  # not run again
    assert rows[1]["spec"]["seed"] == 1 and "marker" not in rows[1]
    assert rows[1]["settings"] == digest
    lines = (tmp_path / "trials.jsonl").read_text().splitlines()
    assert len(lines) == 3  # one new trial appended
    # Everything done: a rerun starts no worker and changes nothing.
    again = matrix.run_matrix(SETTINGS, [cell], tmp_path, workers=1, progress=False)
    assert again == rows
    assert (tmp_path / "trials.jsonl").read_text().splitlines() == lines
    report = build_report(rows, None, tmp_path, "graspd bench grasp (test)")
    text = report.read_text()
    assert "cyl" in text and (tmp_path / "success_per_cell.png").is_file()


def test_trial_cli_success_json_and_bad_input(graspd_bin: Path) -> None:
    out = run(graspd_bin, "trial", "--object", "no-such-object")
    assert out.returncode == 2 and "unknown object" in out.stderr
    assert "Traceback" not in out.stderr
    assert run(graspd_bin, "trial", "--camera", "side").returncode == 2
    assert run(graspd_bin, "trial", "--mass", "-1").returncode == 2
    out = run(graspd_bin, "trial", "--no-shake", "--json")
    doc = json.loads(out.stdout)
    assert out.returncode == (0 if doc["success"] else 1)
    assert doc["spec"]["object"] == "cylinder" and doc["grade"] in ("held", "grasped", "none")
    assert set(doc["timings_ms"]) >= {"perception", "planning", "first_frame_to_first_command"}


def test_bench_grasp_refuses_unknown_parts(graspd_bin: Path, tmp_path: Path) -> None:
    out = run(graspd_bin, "bench", "grasp", "--parts", "table9", "--out", str(tmp_path))
    assert out.returncode == 2 and "unknown parts" in out.stderr


def test_bench_grasp_report_only_runs_no_trial(graspd_bin: Path, tmp_path: Path) -> None:
    row = {"key": "cylinder/fixed/offsets#0", "cell": "cylinder/fixed/offsets"}
    row |= {"table": "table2", "success": True, "grade": "held", "timings_ms": {}}
    (tmp_path / "trials.jsonl").write_text(json.dumps(row) + "\n")
    args = ("bench", "grasp", "--parts", "table2", "--table2-trials", "3", "--report-only")
    out = run(graspd_bin, *args, "--out", str(tmp_path))
    assert out.returncode == 0, out.stderr
    assert "report only: 1 of 6 trials finished" in out.stderr
    assert "1 of 6 trials finished" in (tmp_path / "report.md").read_text()
    assert len((tmp_path / "trials.jsonl").read_text().splitlines()) == 1  # nothing ran


def test_bench_grasp_runs_only_the_cells_asked_for(graspd_bin: Path, tmp_path: Path) -> None:
    rows = [
        {"key": f"{cell}#0", "cell": cell, "table": "table1", "success": True, "grade": "held"}
        | {"timings_ms": {}}
        for cell in ("block/front/none", "cylinder/front/none")
    ]
    (tmp_path / "trials.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    args = ("bench", "grasp", "--parts", "table1", "--trials", "2", "--report-only")
    out = run(graspd_bin, *args, "--cells", "block/front/*", "--out", str(tmp_path))
    assert out.returncode == 0, out.stderr
    # block/front/none and block/front/realsense, 2 trials each; the cylinder's row is left out
    assert "report only: 1 of 4 trials finished" in out.stderr
    none = run(graspd_bin, *args, "--cells", "sphere/*", "--out", str(tmp_path))
    assert none.returncode == 2 and "no cell of table1 matches" in none.stderr


def test_a_hung_trial_is_ended_while_the_others_run_and_only_it_is_charged(
    tmp_path: Path, monkeypatch
) -> None:
    # Trial 0 never ends. Trial 3 ends only once trial 0 has been recorded dead, so it is in
    # flight beside trial 0 when the pool is taken down. One death is fatal here, so a
    # watchdog that charged every trial in flight would record trial 3 dead too; one that
    # fired only when no trial at all finished would have done just that.
    from tests.service import matrix_jobs

    monkeypatch.setenv("MATRIX_ROWS", str(tmp_path / "trials.jsonl"))
    monkeypatch.setattr(matrix, "_MAX_DEATHS_PER_TRIAL", 1)
    settings = dataclasses.replace(
        SETTINGS, eval=dataclasses.replace(SETTINGS.eval, trial_stall_s=8.0)
    )
    cell = matrix.Cell("c", "table1", TrialSpec("cylinder", "front", shake=False), trials=4)
    rows = matrix.run_matrix(
        settings,
        [cell],
        tmp_path,
        workers=2,
        progress=False,
        trial_fn=matrix_jobs.stand_in_trial,
    )
    by_seed = {r["spec"]["seed"]: r for r in rows}
    assert sorted(by_seed) == [0, 1, 2, 3]
    assert by_seed[0]["failure"] == "worker_died" and "1 times" in by_seed[0]["detail"]
    for seed in (1, 2, 3):
        assert by_seed[seed]["success"], by_seed[seed]
    assert by_seed[3]["saw_hung_recorded"]


def test_the_report_counts_the_trials_whose_object_was_knocked_over(tmp_path: Path) -> None:
    knock = {"phase": "grasp", "t_s": 0.5, "tilt_deg": 46.0}
    base = {"cell": "bar/front/realsense", "table": "extended", "timings_ms": {}}
    rows = [
        {
            **base,
            "key": "bar#0",
            "success": False,
            "failure": "knocked_over",
            "knocked_over": knock,
        },
        {**base, "key": "bar#1", "success": True, "grade": "held", "knocked_over": knock},
        {**base, "key": "bar#2", "success": True, "grade": "held", "knocked_over": None},
        {**base, "key": "bar#3", "success": False, "failure": "no_plan", "knocked_over": None},
        {**base, "key": "bar#4", "success": True, "grade": "held"},  # a row from before the code
    ]
    text = build_report(rows, None, tmp_path, "graspd bench grasp (test)").read_text()
    assert "before holding it in 2 trial(s); 1 of them ended held all the same." in text
    assert "| knocked_over | 1 |" in text


def test_a_failed_trials_line_says_what_model_its_plan_stood_on(tmp_path: Path) -> None:
    base = {"cell": "mesh/front/realsense", "table": "extended", "timings_ms": {}}
    plan = {"fingers": ["thumb", "middle", "ring"], "seen": ["ring", "thumb"]}
    rows = [
        {
            **base,
            "key": "mesh#0",
            "success": False,
            "failure": "dropped",
            "detail": "fell",
            "plan": {**plan, "model": "box"},
        },
        {
            **base,
            "key": "mesh#1",
            "success": False,
            "failure": "dropped",
            "detail": "fell",
            "plan": {**plan, "model": "none", "seen": []},
        },
        # A record from before the trial kept the model, and a trial that planned nothing.
        {
            **base,
            "key": "mesh#2",
            "success": False,
            "failure": "dropped",
            "detail": "fell",
            "plan": {"fingers": ["thumb", "ring"]},
        },
        {
            **base,
            "key": "mesh#3",
            "success": False,
            "failure": "no_plan",
            "detail": "none",
            "plan": {"fingers": [], "model": None, "seen": []},
        },
    ]
    lines = build_report(rows, None, tmp_path, "graspd bench grasp (test)").read_text()
    lines = lines.splitlines()
    assert (
        "- `mesh#0`: dropped: fell (planned on a box; contacts on seen points: thumb, ring of "
        "thumb, middle, ring)" in lines
    )
    assert (
        "- `mesh#1`: dropped: fell (planned on the points alone; contacts on seen points: none "
        "of thumb, middle, ring)" in lines
    )
    assert "- `mesh#2`: dropped: fell" in lines
    assert "- `mesh#3`: no_plan: none" in lines


def test_the_report_counts_the_answers_too_low_for_the_side_grasp(tmp_path: Path) -> None:
    from planning.side_reach import TOO_LOW_FOR_THE_SIDE

    def no_plan(key: str, cell: str, why: str) -> dict:
        return {
            "cell": cell,
            "table": "extended",
            "timings_ms": {},
            "key": key,
            "success": False,
            "failure": "no_plan",
            "detail": why,
        }

    low = f"no grasp (index: it closes fully): {TOO_LOW_FOR_THE_SIDE}: only ring and pinky"
    rows = [
        no_plan("a#0", "random_urdfs/882/882.obj@0.00876/front/realsense", low),
        no_plan("a#1", "random_urdfs/882/882.obj@0.00876/front/realsense", low),
        no_plan("b#0", "random_urdfs/394/394.obj@0.00903/front/realsense", low),
        no_plan("c#0", "bar/front/realsense", "no grasp (every set conflicted): move the hand"),
        {**no_plan("d#0", "bar/front/realsense", low), "failure": "dropped"},
    ]
    text = build_report(rows, None, tmp_path, "graspd bench grasp (test)").read_text()
    assert (
        f'Of the 4 `no_plan` failures, 3 ended on the answer "{TOO_LOW_FOR_THE_SIDE}" (at most '
        "two fingers reach below the top from where the hand was): "
        "random_urdfs/394/394.obj@0.00903, random_urdfs/882/882.obj@0.00876." in text
    )
    rows = rows[3:]
    text = build_report(rows, None, tmp_path, "graspd bench grasp (test)").read_text()
    assert "ended on the answer" not in text


def test_the_report_counts_the_lost_objects_the_hand_said_it_lost(tmp_path: Path) -> None:
    """Staged outcomes: three trials whose object the lift left behind (two dropped, one
    slipped), the hand's `grip_lost` event in two of them, and a no-plan trial with the event
    (which does not count: nothing was lifted). The report states 2 of 3."""

    def row(key: str, failure: str, events: tuple[str, ...]) -> dict:
        return {
            "cell": "bar/front/realsense",
            "table": "extended",
            "timings_ms": {},
            "key": key,
            "success": False,
            "failure": failure,
            "detail": "",
            "events": events,
        }

    lost = "grip_lost (no finger in contact; lost on thumb, index)"
    rows = [
        row("a#0", "dropped", ("holding", lost)),
        row("a#1", "dropped", ("holding",)),
        row("a#2", "slipped", ("holding", "grip (thumb: slip)", lost)),
        row("a#3", "no_plan", (lost,)),
    ]
    text = build_report(rows, None, tmp_path, "graspd bench grasp (test)").read_text()
    assert "Of the 3 trial(s) whose object the lift or the hold left behind" in text
    assert "every other finger's gone) in 2." in text
    text = build_report(rows[3:], None, tmp_path, "graspd bench grasp (test)").read_text()
    assert "left behind" not in text
