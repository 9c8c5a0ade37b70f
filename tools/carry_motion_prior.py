"""The learned tracker with motion_prior=$MP (default 0.7) on the tracker benchmark's three carry sequences of each listed object: usage MP=0 tools/carry_motion_prior.py small_circle,pear -> a json line per sequence (mean mm, mean deg, ADD-S, lost)."""
import json, os, pathlib, sys
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "benchmarks"))
import tightfit  # noqa
from tightfit.experiments.tracker_eval import run_sequence, sequence_metrics
from tightfit.perception.learned import LearnedTracker
from tightfit.sim.tracking_models import TRAINING_PEGS, hexagon_profile, workcell_models
from tracker import CARRY_SEEDS, carry_seed  # the benchmark's own seeds (benchmarks/tracker.py)
LearnedTracker.motion_prior = float(os.environ.get("MP", "0.7"))
idx = {l: k for k, l in enumerate([*TRAINING_PEGS, "hexagon"])}
for label in sys.argv[1].split(","):
    peg = hexagon_profile() if label == "hexagon" else label
    for k in range(CARRY_SEEDS):
        seed = carry_seed(idx[label], k)
        rec, info = run_sequence(peg, {"learned": LearnedTracker}, seed=seed, duration_s=20.0)
        out = {m.name: sequence_metrics(rec, "learned", m) for m in workcell_models(peg)}
        print(json.dumps({"label": label, "seed": seed, **{n: (v["trans_mean_mm"], v["rot_mean_deg"], v["adds_auc"], v["lost"]) for n, v in out.items()}}), flush=True)
