"""The `tightfit hand` commands: present, and clear about bad input."""
from __future__ import annotations

import pathlib

from typer.testing import CliRunner

from tightfit.cli import app

runner = CliRunner()


def test_hand_commands_exist():
    r = runner.invoke(app, ["hand", "--help"])
    assert r.exit_code == 0
    for cmd in ("generate", "train", "eval"):
        assert cmd in r.output


def test_train_without_data_says_so(tmp_path: pathlib.Path):
    r = runner.invoke(app, ["hand", "train", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "g.pt")])
    assert r.exit_code == 2
    assert "tightfit hand generate" in r.output


def test_eval_refuses_a_mismatched_weights_file(tmp_path: pathlib.Path):
    bad = tmp_path / "g.pt"
    bad.write_text("garbage")
    r = runner.invoke(app, ["hand", "eval", "--weights", str(bad), "--json"])
    assert r.exit_code == 2
    assert "not a g weights file" in r.output
