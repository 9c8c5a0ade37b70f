"""Does the pear rescan's pick depend on the hole estimate? usage: obj seed out.jsonl [shift_um]
Before each real rescan, rescans with the other objects' poses shifted by +-shift (camera x, y),
restoring the tracker state after each; the trial itself is unchanged."""
import json, sys
import numpy as np
import tightfit  # noqa
from tightfit.perception import learned
obj, seed, out = sys.argv[1], sys.argv[2], sys.argv[3]
shift = float(sys.argv[4]) * 1e-6 if len(sys.argv) > 4 else 20e-6
orig = learned.LearnedTracker.rescan_own_turn
f = open(out, "w")
def logged(self, name):
    t = self._latest_frame().time_s
    rows = []
    s = self._state.get(name)
    if s is not None:
        saved = (s.T_cam_obj.copy(), None if s.velocity_m_s is None else s.velocity_m_s.copy(),
                 self.last_own_turn_scan, self.last_own_turn_sure)
        others = [n for n in self._state if n != name]
        for d in ([shift, 0, 0], [-shift, 0, 0], [0, shift, 0], [0, -shift, 0]):
            keep = {n: self._state[n].T_cam_obj.copy() for n in others}
            for n in others:
                self._state[n].T_cam_obj[:3, 3] += np.array(d)
            a = orig(self, name)
            rows.append((round(float(np.degrees(a)), 3), bool(self.last_own_turn_sure)))
            for n in others:
                self._state[n].T_cam_obj = keep[n]
            s.T_cam_obj, s.velocity_m_s, self.last_own_turn_scan, self.last_own_turn_sure = (
                saved[0].copy(), None if saved[1] is None else saved[1].copy(), saved[2], saved[3])
    a = orig(self, name)
    f.write(json.dumps({"t": t, "turn_deg": round(float(np.degrees(a)), 3), "sure": bool(self.last_own_turn_sure),
                        "shifted": rows}) + "\n"); f.flush()
    return a
learned.LearnedTracker.rescan_own_turn = logged
from tightfit.cli import app
sys.argv = ["tightfit", "run", "--object", obj, "--seed", seed, "--tracker", "learned", "--json"]
app()
