"""one trial with overrides: task seed tracker 'k=v;..' -> prints result line"""
import ast, dataclasses, sys
import tightfit  # noqa
from tightfit.experiments.trial import run_trial
from tightfit.tasks.insertion import default_config
task, seed, tr = sys.argv[1], int(sys.argv[2]), sys.argv[3]
ov = {k.strip(): ast.literal_eval(v) for k, v in (kv.split("=", 1) for kv in filter(None, sys.argv[4].split(";")))} if len(sys.argv) > 4 else {}
r = run_trial(task, seed, tracker=tr, config=dataclasses.replace(default_config(task), **ov)).to_dict()
print(task, seed, tr, ov, r["success"], r["reason"], r["total_s"], r["wall_s"], "plan", r["planning_s"], [(n, round(t, 1)) for n, t in r["phases"]])
