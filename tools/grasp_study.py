"""Grasp phase only, ground truth at each close: OUT tasks seeds [workers] [tracker].

Stops each trial when the grasp loop is done (first call of insert._rescan_own_turn) and records
per close: the true offset of the peg's axis (at its 48 mm grip height) from the true flange axis
just before the fingers close, and at the end the true hang in the hand (tilt, offset)."""
import json, multiprocessing as mp, pathlib, sys


class Done(Exception):
    pass


def run(job):
    import numpy as np
    import tightfit.control.insert as ins
    import tightfit.experiments.trial as trial
    from tightfit.sim.workcell import Workcell

    box = {}

    class W(Workcell):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            box["wc"] = self

    trial.Workcell = W
    closes, state = [], {"cmd": 0.0}

    def watch(wc):
        gt = wc.ground_truth()
        cmd = float(np.mean(wc.hand.commanded()))
        T_f, T_p = gt.T_world_flange(), gt.T_world_peg()
        grip = T_p @ [0, 0, 0.048, 1]
        off = (grip[:3] - T_f[:3, 3])
        off_f = (np.linalg.inv(T_f) @ grip)[:3]  # in the flange frame
        now = wc.clock.now()
        if cmd is not None and state["cmd"] == 0.0 and cmd > 0.0:
            closes.append({"t": round(now, 2), "off_xy_mm": [round(v * 1e3, 1) for v in off[:2]],
                           "off_flange_mm": [round(v * 1e3, 1) for v in off_f[:2]],
                           "flange_above_grip_mm": round(off[2] * -1e3, 1)})
        if closes and "after" not in closes[-1] and now >= closes[-1]["t"] + 1.25:
            closes[-1]["after"] = {"off_flange_mm": [round(v * 1e3, 1) for v in off_f[:2]],
                                   "tilt": round(float(np.degrees(np.arccos(np.clip(T_p[2, 2], -1, 1)))), 1),
                                   "peg_moved_mm": None}
        state["cmd"] = cmd if cmd is not None else 0.0

    orig_init = W.__init__

    def init2(self, *a, **k):
        orig_init(self, *a, **k)
        self.add_observer(watch, 0.02)

    W.__init__ = init2
    end = {}

    def stop(*a, **k):
        wc = box["wc"]
        gt = wc.ground_truth()
        T_fp = np.linalg.inv(gt.T_world_flange()) @ gt.T_world_peg()
        end.update(t=round(wc.clock.now(), 2), tilt_in_hand_deg=round(float(np.degrees(np.arccos(np.clip(-T_fp[2, 2], -1, 1)))), 1),
                   peg_in_flange_mm=[round(v * 1e3, 1) for v in T_fp[:3, 3]])
        raise Done()

    ins._rescan_own_turn = stop
    r = trial.run_trial(job["task"], job["seed"], tracker=job["tracker"])
    return {**job, "reason": r.reason[:140], "hand_actions": r.hand_actions, "closes": closes, "end": end}


if __name__ == "__main__":
    out = pathlib.Path(sys.argv[1])
    tasks, seeds = sys.argv[2].split(","), [int(s) for s in sys.argv[3].split(",")]
    workers = int(sys.argv[4]) if len(sys.argv) > 4 else 2
    tracker = sys.argv[5] if len(sys.argv) > 5 else "learned"
    jobs = [{"task": t, "seed": s, "tracker": tracker} for t in tasks for s in seeds]
    done = {(j["task"], j["seed"]) for j in map(json.loads, out.read_text().splitlines())} if out.exists() else set()
    todo = [j for j in jobs if (j["task"], j["seed"]) not in done]
    with mp.get_context("spawn").Pool(workers, maxtasksperchild=1) as pool, out.open("a") as f:
        for r in pool.imap_unordered(run, todo):
            f.write(json.dumps(r) + "\n"); f.flush(); print(r, flush=True)
