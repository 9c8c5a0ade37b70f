"""The learned model g, its weights file, the data generator and the transfer to the sim hand."""
from __future__ import annotations

import json
import pathlib

import numpy as np
import pytest
import torch

from tightfit.handmodel import datagen
from tightfit.handmodel.policy import (DEFAULT_WEIGHTS, FORMAT, HandPolicy, InvalidVelocityError, TrainConfig,
                                       WeightsMismatchError, build_net, train)


@pytest.fixture(scope="module")
def policy() -> HandPolicy:
    return HandPolicy.load(DEFAULT_WEIGHTS)


def test_committed_weights_have_a_manifest():
    manifest = json.loads((DEFAULT_WEIGHTS.parent / "manifest.json").read_text())
    for key in ("command", "seed", "data", "training", "inference_ms"):
        assert key in manifest
    assert manifest["data"]["triangles"] == 50
    assert DEFAULT_WEIGHTS.stat().st_size < 3e6


def test_prediction_is_shaped(policy):
    # Its speed is measured in benchmarks/handmodel.py (inference_ms), not here.
    assert policy(np.array([0.1, 0.0])).shape == (3,)
    assert policy(np.zeros((5, 2))).shape == (5, 3)
    assert np.allclose(policy(np.zeros((5, 2)))[2], policy(np.array([0.0, 0.0])))


def test_g_follows_the_hand_s_rotation_patterns(policy):
    # +x: the -y finger closes, the +y finger opens; +y: the fingers close, the thumb opens.
    ax = policy(np.array([0.2, 0.0]))
    ay = policy(np.array([0.0, 0.2]))
    assert ax[2] > 0 > ax[1] and abs(ax[0]) < 0.5 * abs(ax[1])
    assert ay[1] > 0 and ay[2] > 0 > ay[0]
    # Odd-ish and growing with the rate.
    assert np.linalg.norm(policy(np.array([0.3, 0.0]))) > np.linalg.norm(ax) > np.linalg.norm(policy(np.array([0.05, 0.0])))
    assert np.linalg.norm(policy(np.zeros(2))) < 0.2 * np.linalg.norm(ax)


@pytest.mark.parametrize("bad", [[np.nan, 0.0], [0.1, np.inf], [0.1, 0.2, 0.3], 0.1])
def test_bad_velocities_raise(policy, bad):
    with pytest.raises(InvalidVelocityError):
        policy(np.asarray(bad))


def test_mismatched_weights_files_are_refused(tmp_path: pathlib.Path):
    net = build_net([16])
    good = {"format": FORMAT, "arch": {"hidden": [16]}, "state_dict": net.state_dict(), "x_scale": [1.0, 1.0],
            "y_scale": [1.0, 1.0, 1.0]}
    path = tmp_path / "g.pt"
    torch.save(good, path)
    assert HandPolicy.load(path)(np.zeros(2)).shape == (3,)
    torch.save({**good, "arch": {"hidden": [32, 32]}}, path)  # shapes do not fit
    with pytest.raises(WeightsMismatchError, match="do not fit"):
        HandPolicy.load(path)
    torch.save({**good, "format": "tracker/1"}, path)
    with pytest.raises(WeightsMismatchError, match="format"):
        HandPolicy.load(path)
    path.write_text("not a torch file")
    with pytest.raises(WeightsMismatchError):
        HandPolicy.load(path)
    with pytest.raises(FileNotFoundError):
        HandPolicy.load(tmp_path / "missing.pt")


def test_generation_resumes_and_training_runs(tmp_path: pathlib.Path):
    cfg = datagen.DataConfig(triangles=2, transitions=60, chunk=20, workers=2)
    first = datagen.generate(cfg, tmp_path, progress=False)
    assert first["made_now"] == 60
    files = sorted(tmp_path.glob("chunk_*.npz"))
    assert len(files) == 3
    files[1].unlink()
    second = datagen.generate(cfg, tmp_path, progress=False)
    assert second["made_now"] == 20 and second["resumed_from"] == 40
    data = datagen.load(tmp_path)
    assert data["Xdot"].shape == (60, 6) and data["a_dot"].shape == (60, 3)
    assert np.all(np.isfinite(data["Xdot"]))
    assert len(np.unique(data["triangle_id"])) == 2
    # Deterministic: the regenerated chunk equals the first one.
    assert files[1].name == "chunk_000_001.npz"
    centres, commands = datagen.sample_grasps(cfg)
    again = datagen.generate_chunk(cfg, centres[0], commands[0], 0, 1, 20)
    np.testing.assert_allclose(again["a_dot"], np.load(files[1])["a_dot"])
    meta = train(data, TrainConfig(hidden=(8,), epochs=2, batch=16), tmp_path / "g.pt", progress=False)
    assert meta["samples_val"] > 0
    assert HandPolicy.load(tmp_path / "g.pt")(np.array([0.1, 0.0])).shape == (3,)


def test_transfer_to_an_outline_the_data_never_contained(policy):
    # g has no object input; the data holds triangles, no outlines. A hexagonal peg in the sim hand.
    from tightfit.handmodel.evaluate import transfer, unseen_profiles
    from tightfit.handmodel.simrig import GraspSetup

    r = transfer(policy, {"hexagon": GraspSetup(unseen_profiles()["hexagon"])}, rates=(0.2,), directions=4)
    row = r["table"]["hexagon"]
    assert row["held_all"]
    assert row["min_cos"] >= 0.8


@pytest.mark.slow
def test_transfer_table_all_pegs(policy):
    from tightfit.handmodel.evaluate import transfer

    r = transfer(policy)
    for name, row in r["table"].items():
        assert row["fraction_cos_ge_0_8"] >= 0.9, name
        assert row["rate_grows_with_command"], name
        assert row["held_all"], name
