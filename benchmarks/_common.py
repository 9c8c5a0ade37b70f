"""Shared bits of the benchmark scripts: the commit measured, the date, writing results.

Only the canonical results (one file per benchmark, CANONICAL) are written to
benchmarks/results/ and committed; anything else a script writes (a partial run, a run on other
seeds, per-trial rows) goes under runs/ at the repository's root, which git ignores.
"""
from __future__ import annotations

import datetime
import json
import pathlib

from tightfit.provenance import machine

RESULTS = pathlib.Path(__file__).resolve().parent / "results"
RUNS = RESULTS.parent.parent / "runs"  # git-ignored: per-trial rows, partial and A/B runs
CANONICAL = ("workcell", "handmodel", "tracker", "insertion", "sweep_scaling", "speed")
# The camera model every benchmark measures with today (the workcell camera's own noise model);
# recorded as "sensing" in the files where sensing matters (tracker, insertion, workcell), so that
# a later "realistic" sensing cannot be confused with it.
SENSING = "ideal"


def provenance() -> dict:
    """The commit measured (with "-dirty" where tracked files other than the results differ from
    it: a benchmark's own results, written by the one before it, do not change what is measured),
    the date and the machine."""
    from tightfit.provenance import git_commit

    commit, dirty = git_commit(RESULTS.parent, ignore=("benchmarks/results/",))
    return {"commit": commit + ("-dirty" if dirty else ""),
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "machine": machine()}


def dumps_result(result: dict) -> str:
    """JSON with an indent of 2, but each row of a "trials" list on one line of its own (so that a
    file with a few hundred trials stays readable and diffs row by row)."""
    if not isinstance(result.get("trials"), list):
        return json.dumps(result, indent=2) + "\n"
    body = {k: v for k, v in result.items() if k != "trials"}
    text = json.dumps(body, indent=2)
    if "trials" in result:
        rows = ",\n".join("    " + json.dumps(r) for r in result["trials"])
        head = text[:-2] + ",\n" if body else "{\n"
        text = head + '  "trials": [' + ("\n" + rows + "\n  " if rows else "") + "]\n}"
    return text + "\n"


def write_result(name: str, result: dict, directory: pathlib.Path | None = None,
                 prov: dict | None = None) -> pathlib.Path:
    """Write result with its commit, date and machine (prov, default: this checkout and machine
    now) to directory/name.json; directory defaults to benchmarks/results/ for a canonical name,
    runs/<benchmark>/ for any other."""
    if directory is None:
        directory = RESULTS if name in CANONICAL else RUNS / name.split("_")[0]
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"{name}.json"
    path.write_text(dumps_result({**result, **provenance(), **(prov or {})}))
    return path
