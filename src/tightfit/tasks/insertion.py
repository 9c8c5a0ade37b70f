"""The tight-tolerance insertion tasks and their hyper-parameters.

`default_config(name)` returns every tunable number of Algorithm 1 for a task (the fields and
their defaults live in tightfit.control.config); callers override fields with
`config.with_overrides({"spiral.max_hover_s": 5})` instead of editing code.
"""
from __future__ import annotations

import numpy as np

from tightfit.control.config import InsertionConfig, SpiralConfig
from tightfit.errors import ConfigError
from tightfit.geometry.profiles import PEG_PROFILES

__all__ = ["TASKS", "InsertionConfig", "default_config"]

TASKS = tuple(PEG_PROFILES)


def default_config(task: str = "large_circle", user_outline: bool = False) -> InsertionConfig:
    """The tuned configuration for a task. Every peg, a user-defined outline included, gets the
    same numbers: the controller is geometry-agnostic (d_o, h and beta0 come from the outline and
    the grasp), except where a peg needs its own, each for a reason of its geometry given below
    (the measurements behind them: docs/experiments/). An unknown task name is refused unless
    user_outline (a user's own peg: the generic numbers)."""
    if task == "pear":
        # Its near-round outline hides its yaw in the fingers (the point-to-plane information of
        # that turn is 1-4 % of the best direction's): search it by touch on the rim (yaw search),
        # wiggle it when wedged (its 0.25 mm hole admits 0.44 deg of yaw, about what the tracker's
        # held yaw is off), look at it from 60 deg of wrist either way where the scan after the
        # lift pins it down nowhere, no yaw hover (the servo only lags the search's swing), and push
        # after 10 s of hovering (the spiral's roll swings its bottom 0.3-1.3 mm, so it seldom
        # reads within hover_xy).
        spiral = SpiralConfig(yaw_search_rad=np.radians(15.0), max_yaw_turn_rad=np.radians(10.0),
                              hover_yaw_rad=float("inf"), jam_wiggle_rad=float(np.radians(0.6)), max_hover_s=10.0)
        cfg = InsertionConfig(spiral=spiral)
        return cfg.with_overrides({"align.own_turn_views_deg": (60.0, -60.0)})
    if task == "rectangle":
        # Along pi_1 the two fingers meet the 30 mm end face near its corners and one slips off;
        # across the narrow axis they share a 50 mm face. Held by that face it pushes after 10 s
        # of hovering on the rim, as a round peg does (the others' corners catch when pushed sooner).
        return InsertionConfig().with_overrides({"grasp.axis": "narrow", "spiral.max_hover_s": 10.0})
    if task not in TASKS and not user_outline:
        raise ConfigError(f"unknown task {task!r}: choose one of {', '.join(TASKS)} "
                          "(a peg of your own: an outline file, `tightfit run --outline FILE`)")
    return InsertionConfig()
