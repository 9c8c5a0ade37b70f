"""Benchmark of the hand model: data throughput, training time, g's inference time, the
equilibrium model against the simulated hand, and the transfer table of g on the simulated hand.

    python benchmarks/handmodel.py            # throughput on a 4k-transition sample, the rest measured
    python benchmarks/handmodel.py --full-generation   # time all 200k transitions (into a temp folder)

Training time and the full generation run are taken from src/tightfit/weights/handmodel/manifest.json (the
run that made the committed weights); the throughput sample is measured here, on 2 workers.
Writes benchmarks/results/handmodel.json.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys
import tempfile

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from _common import write_result  # noqa: E402

import tightfit  # noqa: E402,F401  (sets MUJOCO_GL)
from tightfit.handmodel import datagen  # noqa: E402
from tightfit.handmodel.evaluate import equilibrium_vs_sim, transfer  # noqa: E402
from tightfit.handmodel.policy import DEFAULT_WEIGHTS, HandPolicy, inference_ms  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--full-generation", action="store_true")
    ap.add_argument("--sample", type=int, default=4000)
    args = ap.parse_args()
    manifest = json.loads((DEFAULT_WEIGHTS.parent / "manifest.json").read_text())
    n = 200_000 if args.full_generation else args.sample
    with tempfile.TemporaryDirectory() as tmp:
        cfg = datagen.DataConfig(transitions=n, chunk=min(1000, max(1, n // 8)))
        g = datagen.generate(cfg, pathlib.Path(tmp), progress=True)
    rate = g["transitions_per_s"]
    policy = HandPolicy.load(DEFAULT_WEIGHTS)
    eq = equilibrium_vs_sim()
    tr = transfer(policy, progress=True)
    full = manifest["data"]["generation"]
    result = {
        "generation": {"transitions": manifest["data"]["transitions"], "triangles": manifest["data"]["triangles"],
                       "seconds": full.get("seconds"), "transitions_per_s_full_run": full.get("transitions_per_s"),
                       "workers": 2, "sample_transitions": n, "sample_transitions_per_s": rate,
                       "projected_seconds_for_200k": 200_000 / rate},
        "training": {"seconds": manifest["training"]["seconds"], "samples": manifest["training"]["samples_train"],
                     "epochs": manifest["training"]["train_config"]["epochs"],
                     "val_mse_normalised": manifest["training"]["val_mse_normalised"]},
        "inference_ms": inference_ms(policy),
        "equilibrium_vs_sim": {k: v for k, v in eq.items() if k != "rows"},
        "transfer": {k: {kk: vv for kk, vv in v.items()} for k, v in tr["table"].items()},
        "transfer_overall": {"fraction_cos_ge_0_8": tr["overall_fraction_cos_ge_0_8"],
                             "mean_cos": tr["overall_mean_cos"], "rates_deg_s": tr["rates_deg_s"]},
        "command": " ".join(["python", "benchmarks/handmodel.py", *sys.argv[1:]]),
    }
    path = write_result("handmodel", result)
    print(json.dumps({k: v for k, v in result.items() if k != "transfer"}, indent=2))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
