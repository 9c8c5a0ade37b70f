"""benchmarks/report.py: the README's results block and docs/results.md from small fake result files."""
import importlib.util
import json
import pathlib

import pytest

_SPEC = importlib.util.spec_from_file_location(
    "report", pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "report.py")
report = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(report)

PROV = {"commit": "abc1234", "date": "2027-01-02T03:04:05+00:00", "machine": "x86_64 Test CPU avx2"}
PEGS = ["small_circle", "large_circle", "pear", "triangle", "rectangle"]


def _row(success, median):
    return {"success": success, "trials": 12, "planning_s_mean": 0.02, "planning_s_std": 0.01,
            "total_s_mean": median + 1.0, "total_s_std": 5.0, "total_s_median": median,
            "hand_actions_mean": 100.0, "hand_actions_std": 10.0, "failures": {} if success == 12 else {"timeout": 1}}


def _metrics(mm):
    return {"trans_mean_mm": mm, "rot_mean_deg": 2 * mm, "adds_auc": 99.9, "lost": 0}


def fake_results(d: pathlib.Path, **commits) -> pathlib.Path:
    """The four canonical files in d, all at PROV but where commits= names another commit."""
    d.mkdir(parents=True, exist_ok=True)
    files = {
        "workcell": {"sensing": "ideal", "physics": {"timestep_s": 0.002, "real_time_factor": 6.5, "scene": "s"},
                     "render": {"rgbd_640x480_ms": 11.0}, "arm_error_cm": {"median": 1.1, "max": 2.3, "n_targets": 50},
                     "clearance_mm": {p: 0.25 for p in PEGS}, "wall_penetration_mm_at_10N": 0.03},
        "handmodel": {"generation": {"transitions": 200000, "triangles": 50, "seconds": 800.0},
                      "training": {"seconds": 25.0}, "inference_ms": 0.01,
                      "equilibrium_vs_sim": {"grasps": 24, "max_fingertip_error_mm": 2.8},
                      "transfer": {p: {"directions": 8, "fraction_cos_ge_0_8": 1.0, "mean_cos": 0.97} for p in PEGS}},
        "tracker": {"sensing": "ideal",
                    "sequences": {o: {"learned": _metrics(0.05), "icp": _metrics(0.08)}
                                  for p in PEGS for o in (p, f"{p}_hole")},
                    "rate_hz": {"learned_peg_and_hole": 52.7, "icp_peg_and_hole": 97.6}, "init_pose": {},
                    "unseen": {"name": "hexagon", "learned": _metrics(0.06), "icp": _metrics(0.07)}},
        "insertion": {"trials_per_object": 12, "sensing": "ideal", "trackers": ["oracle", "learned"], "wall_s": 1800.0,
                      "oracle": {p: _row(12, 41.25) for p in PEGS},
                      "learned": {p: _row(11 if p == "pear" else 12, 52.5) for p in PEGS},
                      "paper": {p: {"success": 9, "planning_s_mean": 4.0, "total_s_mean": 77.9,
                                    "hand_actions_mean": 35.2} for p in PEGS},
                      "user_outline": {"name": "hexagon", "tracker": "oracle", "success": 12, "trials": 12},
                      "clearance_0_1mm": {"object": "large_circle", "tracker": "oracle", "success": 12, "trials": 12}},
    }
    for name, data in files.items():
        (d / f"{name}.json").write_text(json.dumps({**data, **PROV, **({"commit": commits[name]} if name in commits
                                                                        else {})}))
    return d


BEFORE = "# tightfit\n\nIntro paragraph.\n\n## Results\n\n"
AFTER = "\nSee [the docs](docs/).\n\n## Licence\n\nMIT\n"


def _readme(tmp_path, body="<!-- results:begin -->\nan old, hand-typed table\n<!-- results:end -->\n"):
    path = tmp_path / "README.md"
    path.write_text(BEFORE + body + AFTER)
    return path


def _args(tmp_path, readme, *extra):
    return ["--results", str(tmp_path / "results"), "--readme", str(readme),
            "--docs", str(tmp_path / "docs" / "results.md"), *extra]


def test_block_replaced_rest_untouched(tmp_path):
    fake_results(tmp_path / "results")
    readme = _readme(tmp_path)
    assert report.main(_args(tmp_path, readme)) == 0
    text = readme.read_text()
    assert text.startswith(BEFORE + "<!-- results:begin -->\n")
    assert text.endswith("<!-- results:end -->\n" + AFTER)
    block = text[len(BEFORE):-len(AFTER)]
    assert "hand-typed" not in block
    assert "| pear | 11/12 | 52.5 | 12/12 | 41.2 | 9 | 77.9 |" in block
    assert "commit `abc1234` on `x86_64 Test CPU avx2`" in block
    assert "52.7 Hz" in block and "Mixed" not in block
    docs = (tmp_path / "docs" / "results.md").read_text()  # the folder was made
    assert "### Table I, learned tracker" in docs and "timeout 1" in docs
    assert docs.count("commit `abc1234`, 2027-01-02 03:04 UTC, machine `x86_64 Test CPU avx2`") >= 5
    # --check: up to date now; out of date once either file is edited by hand.
    assert report.main(_args(tmp_path, readme, "--check")) == 0
    readme.write_text(text.replace("11/12", "12/12"))
    assert report.main(_args(tmp_path, readme, "--check")) == 1
    assert report.main(_args(tmp_path, readme)) == 0
    assert readme.read_text() == text  # rerun: the same bytes
    (tmp_path / "docs" / "results.md").write_text(docs + "typed by hand\n")
    assert report.main(_args(tmp_path, readme, "--check")) == 1


def test_mixed_commits_refused_unless_allowed(tmp_path, capsys):
    fake_results(tmp_path / "results", tracker="def5678")
    readme = _readme(tmp_path)
    original = readme.read_text()
    assert report.main(_args(tmp_path, readme)) == 2
    err = capsys.readouterr().err
    assert "tracker.json at commit def5678" in err and "insertion.json at commit abc1234" in err
    assert readme.read_text() == original and not (tmp_path / "docs").exists()  # nothing written
    assert report.main(_args(tmp_path, readme, "--allow-mixed")) == 0
    text = readme.read_text()
    assert "Mixed commits" in text and "tracker commit `def5678`" in text
    assert "commit `def5678`, 2027-01-02" in (tmp_path / "docs" / "results.md").read_text()


def test_mixed_trials_inside_insertion_refused(tmp_path, capsys):
    d = fake_results(tmp_path / "results")
    ins = json.loads((d / "insertion.json").read_text())
    ins["trial_commits"] = {"abc1234": 100, "0ld0ld0": 68}
    (d / "insertion.json").write_text(json.dumps(ins))
    assert report.main(_args(tmp_path, _readme(tmp_path))) == 2
    assert "0ld0ld0" in capsys.readouterr().err


@pytest.mark.parametrize("body, what", [
    ("no markers at all\n", "<!-- results:begin -->"),
    ("<!-- results:begin -->\nold\n", "<!-- results:end -->"),
    ("<!-- results:end -->\nold\n<!-- results:begin -->\n", "comes before"),
    ("<!-- results:begin -->\n<!-- results:end -->\n<!-- results:begin -->\n", "appears 2 times"),
])
def test_bad_markers_give_a_clear_error(tmp_path, capsys, body, what):
    fake_results(tmp_path / "results")
    readme = _readme(tmp_path, body)
    original = readme.read_text()
    assert report.main(_args(tmp_path, readme)) == 2
    err = capsys.readouterr().err
    assert what in err and "README.md" in err
    assert readme.read_text() == original


def test_missing_result_file_named(tmp_path, capsys):
    d = fake_results(tmp_path / "results")
    (d / "handmodel.json").unlink()
    assert report.main(_args(tmp_path, _readme(tmp_path))) == 2
    assert "handmodel.json" in capsys.readouterr().err
