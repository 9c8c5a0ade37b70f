"""Sweeps (tightfit.experiments.sweep), their store and the reports from it (experiments.results)."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from tightfit.errors import ConfigError
from tightfit.experiments import results
from tightfit.experiments.sweep import RunStore, Sweep, SweepMismatch, parse_seeds, run_sweep

# A trial cut short by its task timeout: a few seconds of wall time, and still a whole trial (the
# workcell, the oracle tracker, the grasp begun), so rows are real rows.
SHORT = {"timeout_s": "2"}
# Fields that must repeat to the bit for the same trial (wall times and provenance may not).
SAME = ("key", "success", "outcome", "reason", "total_s", "hand_actions", "phases", "settings_hash")


def _tiny(name: str = "tiny", seeds: str = "1000-1001", tasks=("large_circle",), **kw) -> Sweep:
    return Sweep.from_dict({"tasks": list(tasks), "trackers": ["oracle"], "seeds": seeds, "set": SHORT, **kw}, name=name)


def test_seeds_and_sweep_files_are_parsed_and_bad_ones_refused(tmp_path) -> None:
    assert parse_seeds("0-3,10") == [0, 1, 2, 3, 10] and parse_seeds("1000-1002") == [1000, 1001, 1002]
    for bad in ("3-1", "a-b", "1..4"):
        with pytest.raises(ConfigError, match="seeds"):
            parse_seeds(bad)
    f = tmp_path / "ab.toml"
    f.write_text('tasks = ["pear", "rectangle"]\nseeds = "1000-1011"\n'
                 '[conditions.base]\ntracker = "learned"\n'
                 '[conditions.hover5]\ntracker = "learned"\nset = {"spiral.max_hover_s" = 5}\n')
    sw = Sweep.from_toml(f)
    assert sw.name == "ab" and [c.name for c in sw.conditions] == ["base", "hover5"]
    assert sw.conditions[1].overrides == {"spiral.max_hover_s": 5} and len(sw.trials()) == 2 * 2 * 12
    assert sw.trials()[0].key == "base/pear/1000" and sw.trials()[1].key == "base/rectangle/1000"  # seed-major
    f.write_text('tasks = ["pear"]\n[conditions.x]\nset = {"spiral.max_hover" = 5}\n')
    with pytest.raises(ConfigError, match="spiral.max_hover_s"):  # a typo is named before any trial
        Sweep.from_toml(f)
    with pytest.raises(ConfigError, match="unknown task"):
        Sweep.from_dict({"tasks": ["typo"]})
    with pytest.raises(ConfigError, match="unknown sweep field"):
        Sweep.from_dict({"tasks": ["pear"], "seed": 3})
    with pytest.raises(ConfigError, match="unknown tracker"):
        Sweep.from_dict({"tasks": ["pear"], "trackers": ["magic"]})
    assert Sweep.from_dict({"tasks": ["pear"]}).seeds == tuple(range(1000, 1012))  # development seeds by default


def test_a_sweep_runs_into_its_store_resumes_and_refuses_to_mix(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("TIGHTFIT_INPROCESS", "1")  # one worker, in this process: the test is about the store
    store = RunStore(tmp_path / "tiny")
    rows = run_sweep(_tiny(), store, workers=1, progress=False)
    assert [r["key"] for r in rows] == ["oracle/large_circle/1000", "oracle/large_circle/1001"]
    for r in rows:
        assert r["outcome"] == "timeout" and 2.0 <= r["total_s"] < 3.0 and r["overrides"] == SHORT
        for field in ("commit", "dirty", "machine", "versions", "settings_hash", "phases", "backend", "tracker"):
            assert field in r, field
    assert json.loads(store.meta_path.read_text())["sweep"] == _tiny().to_dict()
    ran = []
    again = run_sweep(_tiny(), store, workers=1, progress=False, on_row=ran.append)
    assert ran == [] and [r["key"] for r in again] == [r["key"] for r in rows]  # resumed: nothing left to run
    with pytest.raises(SweepMismatch, match="another sweep"):
        run_sweep(_tiny(seeds="1000-1002"), store, workers=1, progress=False)
    # A row recorded by another commit is not mixed in silently.
    lines = store.rows_path.read_text().splitlines()
    other = json.loads(lines[0]) | {"commit": "0000000"}
    store.rows_path.write_text("\n".join([json.dumps(other), *lines[1:]]) + "\n")
    with pytest.raises(SweepMismatch, match="0000000"):
        run_sweep(_tiny(), store, workers=1, progress=False)
    # Nor one whose settings changed since (a default changed, or the row was made with others).
    stale = json.loads(lines[0]) | {"settings_hash": "feedfacefeedface"}
    store.rows_path.write_text("\n".join([json.dumps(stale), *lines[1:]]) + "\n")
    with pytest.raises(SweepMismatch, match="settings"):
        run_sweep(_tiny(), store, workers=1, progress=False)


def test_a_sweep_killed_midway_and_rerun_gives_the_rows_of_an_uninterrupted_one(tmp_path) -> None:
    """kill -9 while the second of three trials runs, then the same command again: the rows equal
    those of a run never interrupted (a cut line, if any, is dropped and its trial run again)."""
    cmd = [sys.executable, "-m", "tightfit.cli", "sweep", "--tasks", "large_circle,small_circle", "--trackers",
           "oracle", "--seeds", "1000", "--set", "timeout_s=2", "--set", "recovery.max_recoveries=0",
           "--workers", "1"]
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    whole = tmp_path / "whole"
    whole.mkdir()
    subprocess.run(cmd + ["--name", "w"], cwd=whole, env=env, check=True, capture_output=True, timeout=300)
    cut = tmp_path / "cut"
    cut.mkdir()
    proc = subprocess.Popen(cmd + ["--name", "w"], cwd=cut, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    rows_file = cut / "runs" / "w" / "trials.jsonl"
    t0 = time.time()
    while not (rows_file.exists() and rows_file.read_text().count("\n") >= 1):
        assert proc.poll() is None and time.time() - t0 < 240, "the first trial did not finish"
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its worker, mid-trial
    proc.wait()
    assert len(RunStore(cut / "runs" / "w").rows()) == 1
    subprocess.run(cmd + ["--name", "w"], cwd=cut, env=env, check=True, capture_output=True, timeout=300)
    a, b = RunStore(whole / "runs" / "w").rows(), RunStore(cut / "runs" / "w").rows()
    assert len(a) == len(b) == 2
    assert sorted([{k: r[k] for k in SAME} for r in a], key=str) == sorted([{k: r[k] for k in SAME} for r in b], key=str)


def test_the_local_and_the_ray_backend_give_the_same_rows(tmp_path) -> None:
    pytest.importorskip("ray", reason="the ray backend is an extra: pip install 'tightfit[ray]'")
    local = run_sweep(_tiny("l", seeds="1000"), RunStore(tmp_path / "l"), workers=1, progress=False)
    on_ray = run_sweep(_tiny("r", seeds="1000"), RunStore(tmp_path / "r"), backend="ray", workers=2, progress=False)
    assert [{k: r[k] for k in SAME} for r in local] == [{k: r[k] for k in SAME} for r in on_ray]
    assert on_ray[0]["backend"] == "ray"


def test_without_ray_the_ray_backend_says_how_to_install_it(monkeypatch, tmp_path) -> None:
    import builtins

    real_import = builtins.__import__

    def no_ray(name, *args, **kwargs):
        if name == "ray":
            raise ImportError("no ray here")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    with pytest.raises(ConfigError, match=r"pip install 'tightfit\[ray\]'"):
        run_sweep(_tiny("nr", seeds="1000"), RunStore(tmp_path / "nr"), backend="ray", workers=1, progress=False)


def _rows(condition: str, successes: list[bool], times: list[float]) -> list[dict]:
    return [{"condition": condition, "task": "pear", "seed": 1000 + i, "clearance_m": 0.00025, "success": s,
             "outcome": "success" if s else "spiral_timeout", "total_s": t, "planning_s": 0.01,
             "hand_actions": 100} for i, (s, t) in enumerate(zip(successes, times))]


def test_compare_says_no_difference_for_a_repeat_and_reports_a_real_drop() -> None:
    base = _rows("a", [True] * 22 + [False] * 2, [50.0 + i % 7 for i in range(24)])
    same = results.compare(base, [r | {"condition": "b"} for r in base])
    assert same.mcnemar_p == 1.0 and same.success_diff == 0.0 and same.time_diff_median_s == 0.0
    assert "no difference in success" in same.verdict and "no difference in task time" in same.verdict
    broken = _rows("b", [True] * 10 + [False] * 14, [80.0 + i % 7 for i in range(24)])
    drop = results.compare(base, broken)
    assert drop.b_only == 0 and drop.a_only == 12 and drop.mcnemar_p < 0.001
    assert drop.success_diff == pytest.approx(-0.5) and drop.success_diff_ci[1] < 0
    assert "drops insertions: 12 of 24" in drop.verdict and "slower by a median 30.0 s" in drop.verdict
    assert results.mcnemar_exact(0, 6) == pytest.approx(2 / 64)  # the smallest count that decides at 0.05
    with pytest.raises(ValueError, match="share no"):
        results.compare(base, [r | {"seed": r["seed"] + 100} for r in broken])


def test_the_table_puts_the_papers_numbers_beside_ours() -> None:
    rows = _rows("learned", [True, True, False], [40.0, 50.0, 0.0])
    md = results.table(rows, fmt="markdown")
    assert "| learned | pear |" in md and "2/3" in md and "77.9 ± 10.3" in md and "9/12" in md
    assert "spiral_timeout 1" in md
    csv = results.table(rows, fmt="csv")
    assert csv.splitlines()[0].startswith("condition,task,planning (s)") and "45.0 ± 5.0" in csv
    with pytest.raises(ValueError, match="unknown format"):
        results.table(rows, fmt="html")


def test_a_forked_trial_gives_the_row_of_a_spawned_one() -> None:
    """The local backend forks each trial from a server that has the package imported (no ~4 s of
    imports a trial); the row is the one a freshly spawned process gives."""
    from tightfit.experiments.sweep import local_backend

    spec = _tiny(seeds="1000", tasks=("pear",)).trials()[0]
    forked = next(local_backend([spec], 1, start="forkserver"))
    spawned = next(local_backend([spec], 1, start="spawn"))
    assert {k: forked[k] for k in SAME} == {k: spawned[k] for k in SAME}


def test_sensing_is_part_of_a_condition_its_hash_and_its_row(tmp_path) -> None:
    sw = Sweep.from_dict({"tasks": ["pear"], "seeds": "1000", "sensing": "realistic",
                          "conditions": {"real": {"tracker": "oracle"}, "ideal": {"tracker": "oracle", "sensing": "ideal"}}})
    real, ideal = sw.trials()
    assert (real.sensing, ideal.sensing) == ("realistic", "ideal")
    assert real.settings_hash() != ideal.settings_hash()  # the same trial otherwise
    with pytest.raises(ConfigError, match="unknown sensing"):
        Sweep.from_dict({"tasks": ["pear"], "sensing": "perfect"})
    rows = run_sweep(_tiny("sensing", seeds="1000", sensing="realistic"), RunStore(tmp_path / "s"), workers=1,
                     progress=False)
    assert rows[0]["sensing"] == "realistic"
