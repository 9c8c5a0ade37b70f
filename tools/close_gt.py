"""Ground truth at every close: peg top - palm axis (world mm and peg-frame mm), tilt. task seeds tracker [cfg overrides]"""
import sys, dataclasses, numpy as np
import tightfit  # noqa
import tightfit.experiments.trial as trial
from tightfit.sim.workcell import Workcell
from tightfit.sim.objects import PEG_HEIGHT_M
from tightfit.robot import openhand
from tightfit.tasks.insertion import default_config

task, seeds, tracker = sys.argv[1], [int(s) for s in sys.argv[2].split(",")], sys.argv[3]
over = eval("dict(" + sys.argv[4] + ")") if len(sys.argv) > 4 else {}
box = {}
class W(Workcell):
    def __init__(self, *a, **k):
        super().__init__(*a, **k); box["wc"] = self
        hand = self.robot.hand; orig = hand.set_actuators
        def sa(a, duration_s=0.2):
            if not np.allclose(a, openhand.OPEN_COMMAND) and np.mean(hand.commanded()) == 0.0:
                gt = self.ground_truth(); T_f, T_p = gt.T_world_flange(), gt.T_world_peg()
                top = T_p[:3, 3] + T_p[:3, 2] * PEG_HEIGHT_M
                off = top - (T_f @ [0, 0, 0.13, 1])[:3]
                xf = T_f[:3, 0]
                a_ = off[:2] @ xf[:2] / np.linalg.norm(xf[:2]); b_ = np.cross(xf[:2] / np.linalg.norm(xf[:2]), off[:2])
                print('close palm', np.round((T_f @ [0, 0, 0.13, 1])[:3]*1e3,1), 'xf', np.round(xf,3), 'top', np.round(top*1e3,1), flush=True); box.setdefault("closes", []).append((round(self.clock.now() if hasattr(self, 'clock') else -1, 1), round(a_ * 1e3, 1), round(float(b_) * 1e3, 1), round(off[2] * 1e3, 1)))
            return orig(a, duration_s)
        hand.set_actuators = sa
trial.Workcell = W
for seed in seeds:
    box.clear()
    cfg = dataclasses.replace(default_config(task), **over)
    r = trial.run_trial(task, seed, tracker=tracker, config=cfg)
    print(f"{task} {seed}: closes (along hand x, across, z; mm) {box.get('closes')}; {r.success} {r.total_s} {r.reason[:80]}", flush=True)
