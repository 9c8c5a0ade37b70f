"""The tight-tolerance insertion tasks and their hyper-parameters in one place.

`default_config(name)` returns every tunable number of Algorithm 1 for a task; callers
override fields with dataclasses.replace instead of editing code.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tightfit.geometry.profiles import PEG_PROFILES


@dataclass(frozen=True)
class InsertionConfig:
    """Hyper-parameters of Algorithm 1 (paper: beta0, beta_f, delta_c, gamma, sigma) and friends."""

    beta0_rad: float | None = None  # None: atan(d_o / 2h) from the grasp (paper eq. 5)
    beta0_scale: float = 0.4  # fraction of the paper's beta0 actually used (the hand's range)
    beta_f_rad: float = np.radians(2.0)  # rotation servo stops below this tilt
    delta_c_m: float = 0.001  # how far below the edge target M goes before rotating (compliance)
    gamma_m: float = 0.0015  # translation servo: xy alignment tolerance
    sigma_m: float = 0.002  # translation servo: step length
    # Alg. 3 stops stepping down where the tracked M lags the commanded descent by this: the peg's
    # edge rests on the top face (oracle, 12 seeds: rectangle 7 -> 9/12, triangle 11 -> 12/12)
    descent_max_lag_m: float = 0.0025
    approach_above_m: float = 0.03  # where the planned move leaves M above the rim
    grasp_axis: str = "pi_1"  # "pi_1" (paper: the principal axis, widest grasp) or "narrow"
    grasp_below_top_m: float = 0.022  # commanded fingertip height below the peg's top face
    lift_m: float = 0.10
    # Flange speed of the grasp's moves with the hand open (down onto the peg, up clear of it for
    # the re-detection, over and down again) and of the lift after it; the 2 cm lift that checks the
    # grasp keeps CARTESIAN_SPEED_M_S (0.05), as does every move near the hole. Oracle, 60 trials,
    # one machine, 0.05 -> 0.1: 59/60 both, 3991 -> 3588 s in all (learned: see the README).
    grasp_speed_m_s: float = 0.10
    grasp_squeeze_rad: float = 0.4  # tendon travel past first contact: sets the grip force
    regrasps: int = 1  # grasp, measure the in-hand offset with the tracker, grasp again
    # Before each close, look at the open hand with the camera and move it over the peg
    # (insert's centre_hand_over, tightfit.perception.hand). Ground truth at the first two closes,
    # learned rectangle seeds 2, 6, 7, 8: the peg's top 4.9-13.8 mm off the palm's axis without,
    # 0.6-2.9 mm with. Off: in the whole benchmark at 7f8b8c1 it cost trials (learned 55 -> 51/60,
    # oracle 58 -> 56/60; the learned trials' recoveries 9 -> 21), for reasons not yet traced.
    grasp_centre_hand: bool = False
    # Before a recovery's set-down, a peg hanging within this of the palm axis gets the grasp's
    # own finger command back (0: never), so that all three fingers hold it when they let go.
    set_down_regrip_below_rad: float = np.radians(15.0)
    # A peg hanging further off is carried down as it hangs, its lowest corner put on the table,
    # and stood up by turning the hand about that corner (False: the wrist turns it upright in
    # the air, where a peg held by two fingers swings about them).
    set_down_pivot_on_table: bool = True
    recoveries: int = 2  # a peg lost (or seen dropped) after the grasp: set down, detect, start over
    rotation_tol_rad: float = np.radians(1.5)
    max_rotation_actions: int = 120
    rotation_max_ease_m: float = 0.002  # a jammed upright rotation rises at most this far to free it
    spiral_amplitude_rad: float = 0.01  # tendon pattern amplitude (about 1.5 deg of object roll)
    spiral_period_s: float = 2.0
    # The hand's spiral fades out over this much of the way into the hole (spiral_insertion's
    # fade_inside_m; inf: never). Learned, 10 trials (the long spirals of 52b841f's benchmark and four
    # others), 5 mm against none: small circle 0 timeout -> 194.6 s, rectangle 2 179.1 -> 120.3, triangle
    # 9 150.7 -> 137.4, small circle 3 104.9 -> 87.4, large circle 2 95.1 -> 77.1, triangle 0 83.2 -> 71.0,
    # large circle 0 46.6 -> 45.4, rectangle 5 82.0 -> 84.4, small circle 1 44.9 -> 54.7; rectangle 7
    # timed out both ways. But in the benchmark at e487d65 (every trial, 5 mm), learned 60 and oracle 84
    # against 52b841f's rows, it lost more than it won (see README): off.
    spiral_fade_inside_m: float = float("inf")
    # A spiral that runs out of time with the peg read this far inside the hole lets go of it
    # (spiral_insertion's let_go; inf: never): the fingers can hold it against a wall, and let go
    # it drops in; where it does not read seated then, the hand grips it again for the recovery.
    # 5 mm in, a peg with 0.25 mm of clearance cannot lean more than 3 deg.
    spiral_let_go_in_m: float = 0.005
    spiral_descend_m_s: float = 0.004
    # ...and once the peg is 3 mm into the hole (spiral_insertion's descend_inside_m_s; None: as
    # above), the push still bounded there. Learned, 12 seeds each, one machine, 10 mm/s against 4:
    # triangle median 60.0 -> 52.4 s (every seed faster), pear 69.7 -> 70.3 s (7 of 12 faster).
    spiral_descend_inside_m_s: float | None = 0.010
    spiral_timeout_s: float = 120.0  # with back-outs a jammed peg gets retries (60 s: 3 fewer of 9 failures seated)
    # Keep matching the hole's yaw with the arm during the spiral (outlines that fit at any yaw,
    # circles, are unaffected: their yaw error is 0). Every non-round peg needs it: 1.5 deg of
    # yaw moves the pear's edge by ~0.5 mm against 0.125 mm of clearance per side.
    spiral_yaw_servo: bool = True
    # Swing the yaw target this far about the tracked alignment once the peg has pushed on the
    # rim for a while without going in (0: off; see default_config for the pear).
    spiral_yaw_search_rad: float = 0.0
    spiral_yaw_search_after_s: float = 20.0  # ...after this long of pushing on the rim
    spiral_yaw_search_period_s: float = 30.0  # ...out to its full swing over one such period
    # A tracker that holds a held peg's poorly seen yaw (the learned one: pear, hexagon) rescans
    # it after this long of pushing on the rim without going in (spiral_insertion's rescan).
    spiral_rescan_every_s: float = 8.0
    # Where that tracker's scan of a held peg's own turn after the lift pins nothing down, the wrist
    # turns the peg to these views (deg about the vertical, from the lift's) and it scans there
    # (insert's _look_for_own_turn; (): never; see default_config for the pear).
    own_turn_views_deg: tuple[float, ...] = ()
    # A peg in the hole that goes no deeper has its yaw target wiggled by this much (spiral_insertion's
    # jam_wiggle; 0: off; see default_config for the pear)
    spiral_jam_wiggle_rad: float = 0.0
    spiral_jam_wiggle_after_s: float = 3.0  # ...once it has gone no deeper for this long
    spiral_jam_wiggle_period_s: float = 3.0
    spiral_hover_xy_m: float = 0.0001  # on the rim and off by more than this: hover, centre, then push
    # On the rim and read off by more than this: hover even once spiral_max_hover_s is spent, for
    # up to spiral_max_coarse_hover_s more (spiral_insertion's coarse_xy_m; inf: off). Pushed on the
    # rim, a peg does not follow the arm's centring steps: learned large circle seed 2 sat 0.55 mm
    # off, read 0.56 mm off, for 30 s while the commanded flange went 5 mm and the encoders' under
    # 1 mm (traced). Every peg, the pear too (README, the spiral: learned pear 4 199.6 -> 74.2 s).
    spiral_coarse_hover_xy_m: float = 0.00035
    spiral_max_coarse_hover_s: float = 30.0
    spiral_max_hover_s: float = 20.0  # hovering in all before the spiral pushes regardless (noisy trackers)
    # ...for an outline that fits its hole at any yaw (circles). On the rim a learned small circle
    # seldom reads both centred to 0.1 mm and upright to 1.5 deg, and its budget ran out hovering
    # while the peg wandered over the top face (traced, seeds 0, 2, 7, 10). Learned, 12 seeds, one
    # machine, 20 -> 10 s: small circle 12/12 both, median 66.7 -> 55.3 s; large circle 12/12 both,
    # 49.4 -> 48.5 s. Not for the triangle: pushed sooner on the rim, a corner catches and turns it
    # in the fingers (learned triangle 11 slipped: 9/12 against 10/12, at 142446e); the rectangle and
    # the pear push after 10 s too, in default_config.
    spiral_max_hover_round_s: float = 10.0
    spiral_backout_tilt_rad: float = np.radians(4.0)  # an entered peg tilted past this backs out
    # A back-out that began tilted stops once the peg reads upright inside the hole, and pushes on
    spiral_resume_when_straight: bool = True
    spiral_hover_when_tilted: bool = True  # on the rim, tilted past backout_tilt: hover (own max_hover_s budget)
    # On the rim with the tracked yaw off by more than this: hover while the wrist turns it (own
    # max_hover_s budget; inf: never). Pressed on the rim a peg does not follow the wrist.
    spiral_hover_yaw_rad: float = float(np.radians(0.5))
    # How far the spiral's yaw servo may turn the wrist in all (a peg slipping in the fingers does
    # not follow it). 20 deg: a rectangle twisted 13-16 deg on the rim sat there 100 s at 10 deg
    # (traced, oracle seed 3); oracle 12 seeds, every peg: 57 -> 58/60. With the yaw hover above the
    # peg follows the wrist, and 20 deg was the limit: oracle rectangle 3 sat 4.4 deg off with the
    # whole 20 deg spent after a 13 deg twist. Hover and 45 deg, oracle rectangle and triangle, 12
    # seeds each: 23/24 against 24/24, mean times 59.0 / 50.9 s against 93.2 / 64.1 (seeds 1, 3 and
    # triangle 9 from 197-219 s to 54-60; rectangle 10 lost: knocked about, then a missed grasp).
    spiral_max_yaw_turn_rad: float = np.radians(45.0)
    # An entered peg that goes no deeper for this long backs out (3 s: oracle 12 seeds, every peg,
    # 58 -> 59/60 and 3885 -> 3727 s in all, but see CARTESIAN_SPEED_M_S for the learned tracker)
    spiral_stall_s: float = 6.0
    spiral_centring_gain: float = 0.2  # fraction of the tracked xy error the arm removes per action (0.5: oscillates)
    spiral_upright_gain_per_s: float = 1.0  # hand rate per rad of tracked tilt while spiralling
    spiral_max_drag_m: float = float("inf")  # the hand's offset from the tracked peg may drift this far while centring
    # The spiral's upright servo keeps each finger's command this near the grasp's: a finger wound
    # open well past first contact (the squeeze is 0.4 rad) lets go (oracle, 12 seeds: rectangle 10
    # -> 12/12 with the set-down regrip; 0.3 lost a small circle; 0.5 rather than 0.4 gave the
    # pear room to turn upright, oracle 59 -> 60/60).
    spiral_max_grip_offset_rad: float = 0.5
    # Inside the hole the hand servoes the peg's tilt only while it reads more than this (inf:
    # never, the walls align it; 0: always). The fingers hold a peg's tilt against the walls: at
    # 1.35 deg a rectangle wedged 14.8 mm in and stayed (traced, learned seed 0).
    spiral_upright_inside_above_rad: float = float("inf")
    # The spiral ends (GraspSlipped, or PegDropped once out of the fingers) where the tracked peg, at
    # the fingers' height, moves in the hand by more than spiral_left_hand_m in each of 3 windows of
    # spiral_left_hand_s in a row: the hand goes on without it. Held, a peg moves 1-4 mm in the hand
    # per 2 s of spiral, or jumps once (oracle rectangle seed 0: 20 mm, then held); left on the
    # hole's top face, learned rectangle seed 6 drifted 4-16 mm per 2 s, for 80 s (traced).
    spiral_left_hand_m: float = 0.004
    spiral_left_hand_s: float = 2.0
    seated_tol_m: float = 0.001
    # A peg read seated, but not this near full depth, is pushed on while it still goes deeper
    # (spiral_insertion's seated_sure_m): the evaluator's bound is seated_tol too, and a tracker a
    # tenth of a millimetre off ended learned pear seed 8 at 24.0 of 25 mm ("not seated").
    seated_sure_m: float = 0.0005
    timeout_s: float = 300.0


TASKS = tuple(PEG_PROFILES)


def default_config(task: str = "large_circle") -> InsertionConfig:
    """The tuned configuration for a task. Every peg, a user-defined outline included, gets the
    same numbers: the controller is geometry-agnostic (d_o, h and beta0 come from the outline
    and the grasp), except where a peg needs its own numbers."""
    if task == "pear":
        # Its near-round outline hides its yaw in the fingers (the point-to-plane information of
        # that turn is 1-4 % of the best direction's): search it by touch on the rim. Learned
        # tracker, seeds 1 and 8: spiral timeouts 6-9 deg off without, inserted with. Only here:
        # for every outline (12 seeds, e826ee5 -> bedb5da) the oracle's triangle, rectangle and
        # pear lost 1-2 trials each, where the swing turned a correctly read peg away.
        # The search turns on top of the bound; the pear's total stays at 10 + 15 deg as measured.
        # No yaw hover: the tracker holds the pear's yaw in the hand at the wrist's, so a yaw off
        # the target is only the servo lagging the search's swing, and hovering stalls the search
        # (oracle seed 3 and learned seed 1 failed with it, which insert without; oracle 7 65 -> 103 s).
        # Wedged in the hole, its yaw is wiggled by 0.6 deg: its 0.25 mm hole admits 0.44 deg of yaw
        # (the rectangle's 0.28, the triangle's 0.34, about the centroid), about what the learned
        # tracker's held pear yaw is off (0.4 deg on average). Learned, 12 seeds, one machine: seeds
        # 0-9 7/10 -> 10/10 (seed 10 had sat 6 mm in for 90 s, 0.4-0.7 deg off, read 0.2). Only here:
        # the tracker sees the other outlines' yaw (0.07 deg), and with it for every outline learned
        # triangle 4 and rectangle 7 timed out, which insert without (198.8 and 225.5 s).
        # Where the scan after the lift pins its yaw down nowhere, it is looked at from 60 deg of
        # wrist either way (learned seeds 9-11 held 4.2-7.6 deg off; see insert's _look_for_own_turn).
        # It pushes after 10 s of hovering on the rim, as the round pegs do: the spiral's tendon pattern
        # swings its bottom round 0.3-1.3 mm, so it seldom reads within 0.1 mm and hovers its budget out
        # (traced, oracle pear seeds 0-11: 3-26 s of hovering, then in at once once pushed). Oracle, 12
        # seeds, one machine, 20 -> 10 s: 12/12 both, median 52.1 -> 41.3 s (seed 4 55.2 -> 72.0, the
        # rest the same or sooner). Learned: 12/12 -> 11/12 (seed 9 timed out), median 70.3 -> 56.1 s;
        # with the rescan's near dips taken as well (perception.learned.SCAN_NEAR_TURN_RAD) 12/12, 52.6 s.
        return InsertionConfig(spiral_yaw_search_rad=np.radians(15.0), spiral_max_yaw_turn_rad=np.radians(10.0),
                               spiral_hover_yaw_rad=float("inf"), spiral_jam_wiggle_rad=float(np.radians(0.6)),
                               own_turn_views_deg=(60.0, -60.0), spiral_max_hover_s=10.0)
    if task == "rectangle":
        # Along pi_1 the two fingers meet the 30 mm end face near its corners and one slips off;
        # across the narrow axis they share a 50 mm face (oracle, 12 seeds: 7/12 against 5/12).
        # Held by that face it pushes after 10 s of hovering on the rim, as a round peg does (the
        # others' corners catch when pushed sooner): learned, one machine, seeds 0-11 11/12 both,
        # median 63.7 -> 58.4 s (oracle 12/12 -> 11/12, seed 1 timed out); fresh seeds 12-23,
        # 20 against 10 s: 7/11 (seed 23 not run) against 11/12.
        return InsertionConfig(grasp_axis="narrow", spiral_max_hover_s=10.0)
    return InsertionConfig()
