"""The generate -> train -> evaluate workflow behind `tightfit hand ...`, with its manifest."""
from __future__ import annotations

import json
import pathlib
import sys

import numpy as np

from tightfit.handmodel import datagen
from tightfit.handmodel.policy import HandPolicy, TrainConfig, inference_ms, train
from tightfit.provenance import machine


def train_and_record(data_dir: pathlib.Path, out: pathlib.Path, epochs: int = 60, seed: int = 0,
                     evaluate: bool = True) -> dict:
    """Train g on data_dir, write the weights and manifest.json beside them (with the transfer
    table on the simulated hand unless evaluate is False); returns the manifest."""
    data = datagen.load(data_dir)
    cfg = TrainConfig(epochs=epochs, seed=seed)
    meta = train(data, cfg, out)
    gen_path = pathlib.Path(data_dir) / "generation.json"
    generation = json.loads(gen_path.read_text()) if gen_path.exists() else {}
    data_cfg = json.loads((pathlib.Path(data_dir) / "config.json").read_text())
    manifest = {
        "weights": pathlib.Path(out).name,
        "command": "tightfit hand generate && tightfit hand train" + (f" --epochs {epochs}" if epochs != 60 else ""),
        "argv": sys.argv,
        "seed": {"data": data_cfg.get("seed"), "train": seed},
        "data": {"transitions": int(len(data["a"])), "triangles": int(len(np.unique(data["triangle_id"]))),
                 "config": data_cfg, "generation": generation},
        "training": meta,
        "inference_ms": inference_ms(HandPolicy.load(out)),
        "machine": machine(),
    }
    if evaluate:
        from tightfit.handmodel.evaluate import transfer

        tr = transfer(HandPolicy.load(out), progress=True)
        manifest["evaluation"] = {"transfer_on_sim_hand": tr["table"], "rates_deg_s": tr["rates_deg_s"],
                                  "overall_fraction_cos_ge_0_8": tr["overall_fraction_cos_ge_0_8"],
                                  "overall_mean_cos": tr["overall_mean_cos"]}
    (pathlib.Path(out).parent / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return manifest


def evaluate_all(weights: pathlib.Path, equilibrium: bool = True, progress: bool = False) -> dict:
    """Transfer table (and the equilibrium check) for a weights file."""
    from tightfit.handmodel.evaluate import equilibrium_vs_sim, transfer

    policy = HandPolicy.load(weights)
    out = {"inference_ms": inference_ms(policy), "transfer": transfer(policy, progress=progress)}
    if equilibrium:
        out["equilibrium_vs_sim"] = equilibrium_vs_sim()
    return out
