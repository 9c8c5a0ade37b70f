import pathlib
import platform

from tightfit.provenance import machine


def test_machine_names_the_architecture_the_cpu_and_its_widest_vector_extension() -> None:
    m = machine()
    assert m.startswith(platform.machine())
    cpuinfo = pathlib.Path("/proc/cpuinfo")
    lines = cpuinfo.read_text().splitlines() if cpuinfo.exists() else []
    models = [line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")]
    if models:
        assert models[0] in m
    flags = next((line.split(":", 1)[1].split() for line in lines if line.startswith("flags")), [])
    widest = "avx512" if "avx512f" in flags else "avx2" if "avx2" in flags else None
    if widest:
        assert m.endswith(widest)


def test_a_checkout_is_dirty_only_where_tracked_files_outside_the_ignored_ones_changed(tmp_path) -> None:
    import subprocess

    from tightfit.provenance import git_commit

    def git(*args):
        subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True)

    git("init", "-q")
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "r.json").write_text("1")
    (tmp_path / "code.py").write_text("x = 1")
    git("add", ".")
    git("-c", "user.email=t@t", "-c", "user.name=t", "commit", "-qm", "c")
    commit, dirty = git_commit(tmp_path)
    assert len(commit) >= 7 and not dirty
    (tmp_path / "new_untracked.txt").write_text("new")  # an untracked file changes nothing measured
    assert git_commit(tmp_path) == (commit, False)
    (tmp_path / "results" / "r.json").write_text("2")  # a benchmark's own result, written by the last one
    assert git_commit(tmp_path) == (commit, True)
    assert git_commit(tmp_path, ignore=("results/",)) == (commit, False)
    (tmp_path / "code.py").write_text("x = 2")
    assert git_commit(tmp_path, ignore=("results/",)) == (commit, True)
    assert git_commit(tmp_path / "nowhere") == ("unknown", False)
