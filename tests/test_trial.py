"""Whole trials: one full insertion, and the ways a trial must end cleanly with a reason."""
from __future__ import annotations

import numpy as np
import pytest

import dataclasses

from tightfit.sim.oracle_tracker import OracleTracker
from tightfit.experiments.trial import run_trial
from tightfit.geometry.profiles import Profile


def test_full_trial_inserts_the_large_circle_with_the_oracle() -> None:
    r = run_trial("large_circle", seed=1, tracker="oracle")
    assert r.success, r
    assert r.depth_mm > 24.0 and r.tilt_deg < 2.0
    assert 0 < r.planning_s < 0.5 and r.total_s < 120 and r.hand_actions > 0
    assert [p[0] for p in r.phases][:4] == ["grasp", "align_yaw", "rotate_beta0", "move_above"]


def test_unreachable_hole_ends_the_trial_with_a_reason() -> None:
    r = run_trial("large_circle", seed=0, tracker="oracle", workcell_overrides={"hole_pose": (0.05, 0.12, 0.0)})  # under the arm
    assert not r.success and r.reason.startswith(("unreachable", "aborted"))


def test_peg_too_large_for_the_hand_is_refused() -> None:
    big = Profile.from_outline("big", [[-0.06, -0.015], [0.06, -0.015], [0.06, 0.015], [-0.06, 0.015]])
    r = run_trial("big", seed=0, tracker="oracle", profile=big)
    assert not r.success and "too large" in r.reason


class _LosesTrack(OracleTracker):
    """The oracle until 8 s of simulated time, then reports the peg lost."""

    def get_poses(self):
        poses = dict(super().get_poses())
        if self.clock.now() > 8.0:
            for name, p in poses.items():
                if not name.endswith("_hole"):
                    poses[name] = dataclasses.replace(p, lost=True, confidence=0.0)
        return poses


def test_lost_track_ends_the_trial_with_a_reason() -> None:
    made = []
    r = run_trial("large_circle", seed=0, tracker="oracle",
                  tracker_factory=lambda wc: made.append(_LosesTrack(wc)) or made[0])
    assert not r.success and r.reason.startswith("tracker_lost")
    assert 8.0 < r.total_s < 20.0
    # The tracker saw every 30 Hz frame, not only those at which the controller asked.
    assert made[0].frames_processed >= 30 * r.total_s - 2
    # What was done before the loss is still reported (the grasp, its hand actions), and the
    # controller tried to set the peg down and detect it again before giving up.
    names = [name for name, _ in r.phases]
    assert names[0] == "grasp" and "recover" in names and set(names) == {"grasp", "recover"}
    assert r.hand_actions >= 1


class _LosesThePegOnce(OracleTracker):
    """The oracle, but from lost_from_s on the peg reads lost until the controller asks for it to
    be detected again."""

    redetected = 0
    lost_from_s = 5.0  # the first closing of the fingers

    def get_poses(self):
        poses = dict(super().get_poses())
        if self.clock.now() > self.lost_from_s and not self.redetected:
            name = next(n for n in poses if not n.endswith("_hole"))
            poses[name] = dataclasses.replace(poses[name], lost=True, confidence=0.0)
        return poses

    def reinitialize(self, names=None, estimator=None, near=None):
        self.redetected += self.clock.now() > self.lost_from_s
        self.asked_near = getattr(self, "asked_near", []) + [(near, self._gt.T_world_peg()[:3, 3])]
        return super().reinitialize(names, estimator)


def test_a_peg_lost_in_the_closing_fingers_is_put_down_and_detected_again() -> None:
    from tightfit.control.config import GraspConfig

    made = []
    r = run_trial("large_circle", seed=0, tracker="oracle",
                  tracker_factory=lambda wc: made.append(_LosesThePegOnce(wc)) or made[0])
    assert made[0].redetected >= 1
    # let go of, it is looked for only near the hand, and the hand is over it
    near, p_peg = next((near, p) for near, p in made[0].asked_near if near is not None)
    point, radius = near["large_circle"]
    assert radius == GraspConfig().let_go_near_m and np.hypot(*(point - p_peg)[:2]) < 0.03
    assert "align_yaw" in [name for name, _ in r.phases]  # the grasp went on after the loss
    assert not r.reason.startswith("tracker_lost")


def test_a_peg_lost_in_the_hand_is_set_down_detected_again_and_inserted() -> None:
    made = []

    def factory(wc):
        made.append(_LosesThePegOnce(wc))
        made[0].lost_from_s = 16.0  # held, after the lift, in the servo loops
        return made[0]

    r = run_trial("large_circle", seed=0, tracker="oracle", tracker_factory=factory)
    names = [name for name, _ in r.phases]
    assert made[0].redetected >= 1 and "recover" in names
    # Started over from a new grasp (on some machines' numerics the second spiral times out and
    # a third grasp inserts: traced on an AMD EPYC, 235.9 s)
    assert names.count("grasp") >= 2 and names[names.index("recover") + 1] == "grasp"
    assert r.success, r.reason


class _LosesThePegInTheLift(_LosesThePegOnce):
    """Loses the peg as soon as the controller says the hand holds it (the lift, before the
    peg's hang in the hand has been seen), until it is detected again."""

    lost_from_s = float("inf")
    truth = None

    def carry(self, name, T_world_carrier=None):
        super().carry(name, T_world_carrier)
        if T_world_carrier is not None and self.lost_from_s == float("inf"):  # the first carry only
            self.lost_from_s = self.clock.now()

    def reinitialize(self, names=None, estimator=None, near=None):
        if self.clock.now() > self.lost_from_s and self.truth is None:
            self.truth = self._gt.T_world_peg()  # where the set-down left it
        return super().reinitialize(names, estimator)


def test_a_peg_lost_in_the_lift_is_set_down_standing_not_dropped() -> None:
    """Before its hang is seen, the set-down takes the grasp's nominal hang: the peg stands on
    the table when the hand opens (opened where it was, a triangle fell 5 cm onto its side)."""
    made = []
    r = run_trial("large_circle", seed=0, tracker="oracle",
                  tracker_factory=lambda wc: made.append(_LosesThePegInTheLift(wc)) or made[0])
    tr = made[0]
    assert np.isfinite(tr.lost_from_s) and tr.redetected >= 1
    names = [name for name, _ in r.phases]
    assert names[names.index("recover") - 1] == "grasp"  # lost before the hang was measured
    assert tr.truth[2, 2] > np.cos(np.radians(10.0))  # standing after the set-down
    assert r.success, r.reason


class _SeesThePegFallenOver(_LosesThePegOnce):
    """Loses the peg in the hand; once detected again, reports it lying on its side."""

    lost_from_s = 16.0

    def get_poses(self):
        poses = dict(super().get_poses())
        if self.redetected:
            name = next(n for n in poses if not n.endswith("_hole"))
            on_side = np.diag([1.0, 0.0, 0.0, 1.0])
            on_side[1, 2], on_side[2, 1] = -1.0, 1.0  # 90 deg about the peg's x axis
            poses[name] = dataclasses.replace(poses[name], T_world_obj=poses[name].T_world_obj @ on_side)
        return poses


class _ReadsTheFirstLiftHigh(OracleTracker):
    """The oracle, but while the peg is up in the hand for the first time it reads 6 cm higher (a
    peg slipping in the fingers read 24-44 mm off: rectangle seed 5, learned tracker)."""

    z_rest = None
    episode = "before"  # -> "lifted" -> "after"
    readings_high = 0

    def get_poses(self):
        poses = dict(super().get_poses())
        name = next(n for n in poses if not n.endswith("_hole"))
        T = poses[name].T_world_obj.copy()
        self.z_rest = T[2, 3] if self.z_rest is None else self.z_rest
        up = T[2, 3] - self.z_rest
        if self.episode == "before" and up > 0.01:
            self.episode = "lifted"
        elif self.episode == "lifted" and up < 0.005:
            self.episode = "after"
        if self.episode == "lifted":
            T[2, 3] += 0.06
            poses[name] = dataclasses.replace(poses[name], T_world_obj=T)
            self.readings_high += 1
        return poses


def test_a_regrasp_does_not_follow_a_height_misreading_up_off_the_peg() -> None:
    """The first grasp holds but its lift reads 6 cm high. Followed in full, the corrected grasp
    closes above the peg and steps down 1 cm per miss: it ran out of grasps. The correction's rise
    is capped at 4 cm (every oracle grasp measures 21-32 mm), and the regrasp holds."""
    made = []
    r = run_trial("large_circle", seed=0, tracker="oracle",
                  tracker_factory=lambda wc: made.append(_ReadsTheFirstLiftHigh(wc)) or made[0])
    assert made[0].episode == "after" and made[0].readings_high > 0  # the misreading happened
    assert "grasp failed" not in r.reason, r.reason
    assert "align_yaw" in [name for name, _ in r.phases]  # held and lifted
    assert r.success, r.reason


class _ReadsTheFirstCheckLiftAside(OracleTracker):
    """The oracle, but once the peg is up 4 cm in the hand for the first time (the top of the first
    check lift) it reads 3 cm aside, until it is detected afresh (a learned tracker slid 15-22 mm
    out of a rectangle's pose in that lift: seed 7). times: so in that many lifts."""

    times = 1
    z_rest = None
    aside = None  # None: not yet; True: reading aside; False: detected afresh since
    at_open = None  # ground truth when the hand first opens after reading aside: height, tilt (deg)
    asides = 0  # lifts read aside so far

    def get_poses(self):
        poses = dict(super().get_poses())
        name = next(n for n in poses if not n.endswith("_hole"))
        T = poses[name].T_world_obj.copy()
        self.z_rest = T[2, 3] if self.z_rest is None else self.z_rest
        if not self.aside and self.asides < self.times and T[2, 3] - self.z_rest > 0.04:
            self.aside = True
            self.asides += 1
        if self.aside:
            T[0, 3] += 0.03
            poses[name] = dataclasses.replace(poses[name], T_world_obj=T)
        return poses

    def reinitialize(self, names=None, estimator=None, near=None):
        if self.aside:
            self.aside = False  # detected afresh: reads true from here on
        return super().reinitialize(names, estimator)


def test_a_misreading_after_the_check_lift_is_a_loss_and_the_peg_goes_back_down_before_it_is_let_go() -> None:
    """Read 3 cm from where the lift took it and from where it was, the peg is lost to the tracker:
    the hand takes it back down the lift and as far as it was carried up, opens, and the grasp
    starts afresh on the peg detected again. Opened at the top of the lift, a rectangle held 16 deg
    off upright fell over (learned seed 7)."""
    from tightfit.robot import openhand

    made = []

    def factory(wc):
        tr = _ReadsTheFirstCheckLiftAside(wc)
        gt, hand, set_actuators = wc.ground_truth(), wc.hand, wc.hand.set_actuators  # the sim's side: a spy

        def recording(a, duration_s=0.2):
            if np.allclose(a, openhand.OPEN_COMMAND) and tr.aside and tr.at_open is None:
                T = gt.T_world_peg()
                tr.at_open = (T[2, 3], np.degrees(np.arccos(np.clip(T[2, 2], -1, 1))))
            set_actuators(a, duration_s)

        hand.set_actuators = recording
        made.append(tr)
        return tr

    r = run_trial("large_circle", seed=0, tracker="oracle", tracker_factory=factory)
    tr = made[0]
    assert tr.aside is False, "the misreading never happened, or the peg was not detected afresh"
    height, tilt = tr.at_open
    assert height < 0.006 and tilt < 6.0, tr.at_open  # back on the table, not 4-5 cm up
    assert "align_yaw" in [name for name, _ in r.phases]  # grasped afresh and lifted
    assert r.success, r.reason


def test_the_grasp_after_the_last_lost_lift_is_checked_too() -> None:
    """Lost in every check lift the grasp loop allows, the peg is set down and grasped once more,
    and that last grasp is lifted and checked like the others, not given up unlifted (traced,
    learned rectangle seed 7: its fourth grasp held the peg 2 deg off upright, and the trial ended
    "grasp failed")."""
    from tightfit.tasks.insertion import default_config

    made = []

    def factory(wc):
        tr = _ReadsTheFirstCheckLiftAside(wc)
        tr.times = default_config("large_circle").grasp.regrasps + default_config("large_circle").grasp.retries
        made.append(tr)
        return tr

    r = run_trial("large_circle", seed=0, tracker="oracle", tracker_factory=factory)
    assert made[0].asides == made[0].times and made[0].aside is False
    assert "align_yaw" in [name for name, _ in r.phases], r.reason  # held and lifted
    assert r.success, r.reason


class _ReadsThePegHighUntilDetectedAgain(OracleTracker):
    """The oracle, but it reads the peg 3 cm higher than it is until it is detected afresh."""

    high = True

    def get_poses(self):
        poses = dict(super().get_poses())
        if self.high:
            name = next(n for n in poses if not n.endswith("_hole"))
            T = poses[name].T_world_obj.copy()
            T[2, 3] += 0.03
            poses[name] = dataclasses.replace(poses[name], T_world_obj=T)
        return poses

    def reinitialize(self, names=None, estimator=None, near=None):
        self.high = False
        return super().reinitialize(names, estimator)


def test_fingers_that_closed_on_air_open_where_the_check_lift_left_them() -> None:
    """Grasped 3 cm high (a misreading), the small circle is pulled up into the palm, and the
    regrasp's height correction closes the fingers over its top, on air. The check lift does not
    lift it; the fingers then open where that lift left them, not taken back down over the peg
    (opened there, a finger swept learned small circle 10 over), and the peg still stands."""
    from tightfit.control.config import GraspConfig
    from tightfit.robot import openhand

    closes, opens = [], []

    def factory(wc):
        tr = _ReadsThePegHighUntilDetectedAgain(wc)
        gt, hand, set_actuators = wc.ground_truth(), wc.hand, wc.hand.set_actuators  # the sim's side: a spy

        def recording(a, duration_s=0.2):
            opening = np.allclose(a, openhand.OPEN_COMMAND)
            z = gt.T_world_flange()[2, 3]
            set_actuators(a, duration_s)
            touching = any(c[1].startswith("hand/") for c in gt.contacts_of(wc.peg_name))
            tilt = float(np.degrees(np.arccos(np.clip(gt.T_world_peg()[2, 2], -1.0, 1.0))))
            (opens if opening else closes).append((z, touching, tilt))

        hand.set_actuators = recording
        return tr

    run_trial("small_circle", seed=0, tracker="oracle", tracker_factory=factory)
    first, regrasp = closes[:2]
    assert first[1] and not regrasp[1], closes  # held, then closed on air
    assert regrasp[0] - first[0] > 0.02  # the miss was the height correction's
    z_open, touching, tilt = opens[2]  # opens: at the start, the regrasp's release, after the miss
    assert z_open - regrasp[0] > GraspConfig().check_lift_m - 0.003, (opens, regrasp)  # at the check lift's height
    assert not touching and tilt < 2.0, opens[2]  # clear of the peg, which still stands


def test_the_regrasp_puts_the_peg_down_before_letting_go() -> None:
    """The closing fingers carry the peg 21-32 mm up. Let go from there after the check lift, the
    oracle triangle (seed 4, held 10 deg off upright) toppled, and every grasp after it closed on
    air. Put down onto the table first, it stands, and the regrasp holds it."""
    r = run_trial("triangle", seed=4, tracker="oracle")
    assert "grasp failed" not in r.reason and "fell over" not in r.reason, r.reason
    assert "align_yaw" in [name for name, _ in r.phases]  # held and lifted


def test_a_peg_that_fell_over_when_set_down_ends_the_trial_with_a_reason() -> None:
    r = run_trial("large_circle", seed=0, tracker="oracle", tracker_factory=_SeesThePegFallenOver)
    assert r.reason.startswith("aborted: the peg fell over"), r.reason
    assert not r.success and [name for name, _ in r.phases][-1] == "recover"  # no grasp at it
    # The planning done before the abort is reported (it read 0.0 on every aborted trial).
    assert 0.0 < r.planning_s < 0.5, r.planning_s


def test_a_spiral_out_of_time_is_tried_again_from_a_fresh_grasp_while_time_is_left() -> None:
    from tightfit.tasks.insertion import default_config

    # Half a second of spiral cannot seat a peg 25 mm above the floor: every attempt times out.
    cfg = default_config("large_circle").with_overrides({"spiral.timeout_s": 0.5})
    r = run_trial("large_circle", seed=0, tracker="oracle", config=cfg)
    names = [name for name, _ in r.phases]
    assert names.count("spiral") == cfg.recovery.max_recoveries + 1 and names.count("recover") == cfg.recovery.max_recoveries
    assert names.count("grasp") == cfg.recovery.max_recoveries + 1
    assert r.reason == "spiral_timeout" and not r.success


def test_a_peg_held_leaning_is_set_down_upright_just_above_the_table() -> None:
    """A spiral out of time with the peg leaning in the fingers (beta_f 20 deg leaves the
    rectangle ~9 deg off the vertical): the set-down stands it up and lowers it to the table
    before the fingers open (let go as it hung, from 1 cm, such a peg can fall over)."""
    from tightfit.robot import openhand
    from tightfit.tasks.insertion import default_config

    cfg = default_config("rectangle").with_overrides({"spiral.timeout_s": 0.5, "align.beta_f_rad": np.radians(20.0),
                                                      "recovery.max_recoveries": 1})
    opened = []  # ground truth when the hand is told to open (for the test only): time, height, tilt

    def factory(wc):
        gt, hand, set_actuators = wc.ground_truth(), wc.hand, wc.hand.set_actuators  # the sim's side: a spy

        def recording(a, duration_s=0.2):
            if np.allclose(a, openhand.OPEN_COMMAND):
                T = gt.T_world_peg()
                opened.append((wc.clock.now(), T[2, 3], np.degrees(np.arccos(np.clip(T[2, 2], -1, 1)))))
            set_actuators(a, duration_s)

        hand.set_actuators = recording
        return OracleTracker(wc)

    r = run_trial("rectangle", seed=0, tracker="oracle", tracker_factory=factory, config=cfg)
    t_recover = next(t for name, t in r.phases if name == "recover")
    t_next = next(t for name, t in r.phases if name == "grasp" and t > t_recover)
    at_release = [o for o in opened if t_recover < o[0] < t_next][0]
    assert at_release[1] < 0.005 and at_release[2] < 4.0, at_release  # base height (m), tilt (deg)
    assert "fell over" not in r.reason


def test_a_peg_slipped_in_the_fingers_is_stood_up_on_the_table_about_its_corner() -> None:
    """The pivot set-down (set_down_pivot_on_table), forced here for a rectangle left leaning by
    a spiral out of time (every hang counts as slipped with the regrip threshold at 0): the peg
    is put down tilted, its corner on the table, and the hand turns about that corner until it
    stands; the hand backs off and opens, and the peg stays standing for the fresh grasp."""
    from tightfit.robot import openhand
    from tightfit.tasks.insertion import default_config

    cfg = default_config("rectangle").with_overrides({"spiral.timeout_s": 0.5, "align.beta_f_rad": np.radians(20.0),
                                                      "recovery.max_recoveries": 1, "recovery.regrip_below_rad": 0.0})
    trace, opened = [], []  # ground truth every 0.05 s (for the test only): time, lowest point, tilt; open times

    def factory(wc):
        gt, hand, set_actuators = wc.ground_truth(), wc.hand, wc.hand.set_actuators  # the sim's side: a spy

        def state():
            T = gt.T_world_peg()  # frame at the centre of the peg's bottom face
            low = T[2, 3] + float(np.min(wc.config.peg_profile.vertices @ T[2, :2]))  # its lowest corner
            return wc.clock.now(), low, np.degrees(np.arccos(np.clip(T[2, 2], -1, 1)))

        def recording(a, duration_s=0.2):
            if np.allclose(a, openhand.OPEN_COMMAND):
                opened.append(wc.clock.now())
            set_actuators(a, duration_s)

        hand.set_actuators = recording
        wc.add_observer(lambda w: trace.append(state()), 0.05)
        return OracleTracker(wc)

    r = run_trial("rectangle", seed=0, tracker="oracle", tracker_factory=factory, config=cfg)
    t_recover = next(t for name, t in r.phases if name == "recover")
    t_open = [t for t in opened if t > t_recover][0]
    during = [s for s in trace if t_recover < s[0] < t_open]
    # On the table by its corner while still leaning: the pivot, not an upright set-down in the air.
    assert any(low < 0.002 and tilt > 4.0 for _, low, tilt in during), min(during, key=lambda s: s[1])
    after = [s for s in trace if t_open + 1.0 < s[0] < t_open + 2.0]
    assert after and max(tilt for _, _, tilt in after) < 4.0, after[-1]
    assert "fell over" not in r.reason, r.reason


def test_a_recovery_gives_the_fingers_the_grasp_command_back_before_they_let_go() -> None:
    """The servos leave the fingers on differential commands (after a long spiral the thumb of a
    small circle was off the peg, and the two fingers pushed the standing peg over as they
    opened: seed 5). The set-down returns them to the grasp's own command first, so all three
    fingertips hold the peg when it is let go, and it stays standing."""
    from tightfit.robot import openhand
    from tightfit.tasks.insertion import default_config

    cfg = default_config("large_circle").with_overrides({"spiral.timeout_s": 4.0, "recovery.max_recoveries": 1})
    commands, at_open = [], []  # every hand command; ground truth when the recovery opens the hand

    def factory(wc):
        gt, hand, set_actuators = wc.ground_truth(), wc.hand, wc.hand.set_actuators  # the sim's side: a spy

        def recording(a, duration_s=0.2):
            if np.allclose(a, openhand.OPEN_COMMAND) and commands and wc.clock.now() > 10.0:
                tips = {c[1] for c in gt.contacts_of(wc.peg_name) if c[1].endswith("_tip")}
                at_open.append((hand.commanded(), len(tips)))
            commands.append(np.array(a, dtype=float))
            set_actuators(a, duration_s)

        hand.set_actuators = recording
        return OracleTracker(wc)

    r = run_trial("large_circle", seed=0, tracker="oracle", tracker_factory=factory, config=cfg)
    names = [name for name, _ in r.phases]
    assert "recover" in names and names.count("grasp") == 2, names
    grasp = next(c for c in commands if not np.allclose(c, openhand.OPEN_COMMAND))
    held, n_tips = at_open[0]
    np.testing.assert_allclose(held, grasp, atol=1e-9)  # not the spiral's last command
    assert n_tips == 3
    assert "fell over" not in r.reason


def test_same_seed_same_trial() -> None:
    a = run_trial("triangle", seed=1, tracker="oracle")
    b = run_trial("triangle", seed=1, tracker="oracle")
    assert (a.success, a.reason, a.total_s, a.hand_actions, a.depth_mm) == (b.success, b.reason, b.total_s, b.hand_actions, b.depth_mm)


def test_recording_a_video_does_not_change_the_frames_a_tracker_sees(tmp_path) -> None:
    """A camera frame is rendered on its first request: a video recorder must take the frame the
    tracker asked for, not render one earlier (which changed a learned trial from 80.6 s to 56.2 s)."""
    from tightfit.experiments.render import attach_video
    from tightfit.sim.workcell import Workcell, WorkcellConfig

    wc = Workcell(WorkcellConfig(peg="large_circle", seed=0))
    try:
        cam = wc.camera
        asked = []
        wc.add_observer(lambda w: asked.append(cam.latest_frame().time_s), 0.25 / cam.frame_rate_hz)  # a tracker
        writer = attach_video(wc, tmp_path / "v.gif")
        wc.step_for(0.5)
        writer.close()
        assert writer.n_frames >= 4
        assert cam.frames_rendered == len(set(asked))  # every frame rendered was one the tracker asked for
    finally:
        wc.close()


def test_controller_never_reads_ground_truth(monkeypatch) -> None:
    """Every ground-truth read during a trial comes from the evaluator or the oracle tracker."""
    import inspect

    from tightfit.sim import evaluation

    callers: set[str] = set()
    real = evaluation.body_pose

    def spy(*args, **kwargs):
        for frame in inspect.stack()[1:]:
            if not frame.filename.endswith("evaluation.py"):
                callers.add(frame.filename.replace("\\", "/"))
                break
        return real(*args, **kwargs)

    monkeypatch.setattr(evaluation, "body_pose", spy)
    run_trial("large_circle", seed=1, tracker="oracle")
    assert callers, "the spy saw nothing: the test would pass vacuously"
    assert not [c for c in callers if "/tightfit/control/" in c], callers
    assert all(c.endswith(("sim/oracle_tracker.py", "experiments/trial.py")) for c in callers), callers


def test_a_traced_trial_is_the_same_trial_and_its_trace_shows_the_insertion(tmp_path) -> None:
    import csv

    plain = run_trial("large_circle", seed=1, tracker="oracle")
    traced = run_trial("large_circle", seed=1, tracker="oracle", trace=tmp_path / "t.csv")
    assert (traced.success, traced.reason, traced.total_s, traced.hand_actions) == (
        plain.success, plain.reason, plain.total_s, plain.hand_actions)
    rows = list(csv.DictReader((tmp_path / "t.csv").open()))
    assert (tmp_path / "t.png").stat().st_size > 10_000
    assert len(rows) == pytest.approx(traced.total_s / 0.1, abs=3)
    assert [r["phase"] for r in rows][-1] == traced.phases[-1][0]
    # The oracle's estimate is the truth (of its latest 30 Hz frame); the peg starts on the table,
    # is carried over the rim, and ends seated.
    assert float(np.median([float(r["tracked_error_mm"]) for r in rows])) < 0.5
    assert float(rows[0]["above_rim_mm"]) < 0 < max(float(r["above_rim_mm"]) for r in rows)
    assert float(rows[-1]["above_rim_mm"]) == pytest.approx(-traced.depth_mm, abs=0.05)
    assert int(rows[len(rows) // 2]["finger_contacts"]) > 0  # held midway
    # What the controller saw of the peg's offset from the hole's axis is the truth here too.
    seen = np.array([[float(r[k]) for k in ("off_x_mm", "off_y_mm", "tracked_off_x_mm", "tracked_off_y_mm")]
                     for r in rows])
    assert float(np.median(np.abs(seen[:, :2] - seen[:, 2:]))) < 0.5
    assert max(abs(float(r[k])) for r in rows for k in ("hole_error_x_mm", "hole_error_y_mm")) < 0.05
    assert all(float(r["yaw_error_deg"]) == 0.0 for r in rows)  # a circle fits at any yaw


def test_a_trace_must_be_a_csv_file(tmp_path) -> None:
    from tightfit.experiments.trace import write_trace

    with pytest.raises(ValueError, match=r"\.csv"):
        write_trace([{"t_s": 0.0}], tmp_path / "t.json")


@pytest.mark.parametrize("task", ["large_circle", "triangle"])
def test_the_spiral_gets_the_round_hover_budget_only_for_an_outline_that_fits_at_any_yaw(task, monkeypatch) -> None:
    """A round peg pushes after spiral_max_hover_round_s of hovering on the rim; an outline with
    corners hovers for spiral_max_hover_s (pushed sooner, a corner catches and turns it)."""
    import tightfit.control.phases.spiral as spiral_mod
    from tightfit.tasks.insertion import default_config

    budgets = []

    def spiral_that_records(*args, **kwargs):
        budgets.append(kwargs["max_hover_s"])
        return False

    monkeypatch.setattr(spiral_mod, "spiral_insertion", spiral_that_records)
    cfg = default_config(task).with_overrides({"spiral.max_hover_s": 17.0, "spiral.max_hover_round_s": 7.0,
                                               "recovery.max_recoveries": 0})
    r = run_trial(task, seed=0, tracker="oracle", config=cfg)
    assert r.reason == "spiral_timeout", r.reason
    assert budgets == [7.0 if task == "large_circle" else 17.0]


def test_the_pears_spiral_gets_its_config(monkeypatch) -> None:
    """The yaw search's and the jam wiggle's timing and the seated rule's margin come from the
    task's InsertionConfig (the pear's search is on by default_config)."""
    import tightfit.control.phases.spiral as spiral_mod
    from tightfit.tasks.insertion import default_config

    seen = []

    def spiral_that_records(ctx, cfg, timeout_s, **kwargs):
        seen.append((cfg, kwargs))
        return False

    monkeypatch.setattr(spiral_mod, "spiral_insertion", spiral_that_records)
    cfg = default_config("pear").with_overrides({
        "spiral.yaw_search_after_s": 7.0, "spiral.yaw_search_period_s": 11.0, "spiral.jam_wiggle_after_s": 1.5,
        "spiral.jam_wiggle_period_s": 2.5, "spiral.seated_sure_m": 0.0003, "recovery.max_recoveries": 0})
    r = run_trial("pear", seed=0, tracker="oracle", config=cfg)
    assert r.reason == "spiral_timeout", r.reason
    ((spiral_cfg, kw),) = seen
    assert (spiral_cfg.yaw_search_after_s, spiral_cfg.yaw_search_period_s) == (7.0, 11.0)
    assert (spiral_cfg.jam_wiggle_after_s, spiral_cfg.jam_wiggle_period_s) == (1.5, 2.5)
    assert spiral_cfg.seated_sure_m == 0.0003
    assert kw["yaw_search_rad"] == pytest.approx(np.radians(15.0))


def test_a_spiral_out_of_time_with_the_peg_deep_in_the_hole_lets_go_and_the_peg_drops_in() -> None:
    """The oracle's large circle 1 is a few millimetres into its hole 3 s into the spiral: with a
    3 s spiral timeout the spiral lets go of it there, it drops to the floor, and the trial ends
    seated with the hand open, without a recovery."""
    from tightfit.tasks.insertion import default_config

    cfg = default_config("large_circle").with_overrides({"spiral.timeout_s": 3.0})
    r = run_trial("large_circle", seed=1, tracker="oracle", config=cfg)
    names = [name for name, _ in r.phases]
    assert names[-3:] == ["spiral", "let_go", "done"] and "recover" not in names
    assert r.success and r.depth_mm > 24.0, r


class _LosesThePegDeepInTheHole(OracleTracker):
    """The oracle, but once the peg is 10 mm into its hole it reads lost, at its last pose before,
    until the controller starts the tracker again (initialize): a peg deep in the hole is mostly
    hidden, behind the fingers too (traced, learned rectangle 9: lost 17 mm in)."""

    def initialize(self, T_world_objs):
        if getattr(self, "lost_at", None):  # started again after the loss
            self.started_again = getattr(self, "started_again", []) + [
                (np.array(T_world_objs[self._peg]), self._gt.T_world_peg(), self._gt.T_world_hole())]
        super().initialize(T_world_objs)

    def get_poses(self):
        poses = dict(super().get_poses())
        self._peg = next(n for n in poses if not n.endswith("_hole"))
        hole = next(n for n in poses if n.endswith("_hole"))
        T_hole_peg = np.linalg.inv(poses[hole].T_world_obj) @ poses[self._peg].T_world_obj
        if not getattr(self, "started_again", None) and (getattr(self, "lost_at", None) or (
                -0.001 < T_hole_peg[2, 3] < 0.015 and np.hypot(*T_hole_peg[:2, 3]) < 0.002)):
            self.lost_at = getattr(self, "lost_at", None) or self.clock.now()
            poses[self._peg] = dataclasses.replace(poses[self._peg], T_world_obj=self._last, lost=True, confidence=0.0)
        else:
            self._last = poses[self._peg].T_world_obj.copy()
        return poses


def test_a_peg_lost_deep_in_the_hole_is_let_go_and_the_tracker_starts_again_on_the_floor() -> None:
    """The oracle's large circle 1, lost 10 mm into its hole: the hand lets go of it, the tracker
    starts again from its last pose moved down to the hole's floor, reads it seated there, and the
    trial ends seated with the hand open, without a recovery."""
    made = []
    r = run_trial("large_circle", seed=1, tracker="oracle",
                  tracker_factory=lambda wc: made.append(_LosesThePegDeepInTheHole(wc)) or made[0])
    names = [name for name, _ in r.phases]
    assert made[0].lost_at is not None and len(made[0].started_again) == 1
    assert names[-3:] == ["spiral", "let_go", "done"] and "recover" not in names
    T_start, T_peg, T_hole = made[0].started_again[0]
    # started on the floor, on the axis, where the peg (let go 1 s before) has fallen to
    assert np.linalg.norm(T_start[:3, 3] - T_hole[:3, 3]) < 0.001
    assert np.linalg.norm(T_peg[:3, 3] - T_hole[:3, 3]) < 0.002
    assert r.success and r.depth_mm > 24.0, r


def test_a_spiral_ended_by_a_peg_lost_in_the_hole_is_not_called_a_timeout(monkeypatch) -> None:
    """The spiral's lost_inside hands over a peg the tracker lost deep in the hole: it is let go
    there, and where it is not seen seated the attempt ends with the reason lost_in_hole, not
    spiral_timeout (no time ran out)."""
    import tightfit.control.phases.spiral as spiral_mod
    from tightfit.tasks.insertion import default_config

    def spiral_that_loses_the_peg(*args, **kwargs):
        return kwargs["lost_inside"](np.eye(4))  # last read on the hole's axis at its floor

    monkeypatch.setattr(spiral_mod, "spiral_insertion", spiral_that_loses_the_peg)
    cfg = default_config("large_circle").with_overrides({"recovery.max_recoveries": 0})
    r = run_trial("large_circle", seed=0, tracker="oracle", config=cfg)
    assert not r.success
    assert r.reason == "lost_in_hole", r.reason
    assert [n for n, _ in r.phases][-2:] == ["let_go", "done"]
