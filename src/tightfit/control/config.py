"""Every tunable number of the insertion controller, in one place, grouped by phase.

`InsertionConfig` holds one sub-config per phase of Algorithm 1 (grasp, align, approach, spiral,
recovery); each phase function takes its own sub-config, so each default exists here and
nowhere else. Configs check themselves when made (`ConfigError` names the field and the allowed
range), and `with_overrides({"spiral.max_hover_s": 5})` (or "5", as the CLI's `--set` gives it)
returns a changed copy. Why each default is what it is: docs/controller.md and the dated notes
in docs/experiments/.
"""
from __future__ import annotations

import dataclasses
import difflib
import typing
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from tightfit.errors import ConfigError
from tightfit.settings import INF, Section, base_type, num


@dataclass(frozen=True)
class GraspConfig(Section):
    """Grasp along pi_1 (or the narrow axis), check it with a short lift, grasp again, lift."""

    SECTION: typing.ClassVar[str] = "grasp"
    axis: str = num("pi_1", choices=("pi_1", "narrow"))  # paper: pi_1, the principal axis (widest grasp)
    below_top_m: float = num(0.022, hi=0.1)  # commanded fingertip height below the peg's top face
    lift_m: float = num(0.10, hi=0.5)
    # Flange speed of the grasp's moves with the hand open and of the lift after it; the check
    # lift and every move near the hole keep cartesian.CARTESIAN_SPEED_M_S.
    speed_m_s: float = num(0.10, lo=1e-3, hi=0.5)
    squeeze_rad: float = num(0.4, hi=2.0)  # tendon travel past first contact: sets the grip force
    regrasps: int = num(1, hi=10)  # grasp, measure the in-hand offset with the tracker, grasp again
    retries: int = num(2, hi=10)  # extra grasps after a miss
    check_lift_m: float = num(0.02, hi=0.1)  # the short lift that checks a grasp
    # The regrasp's height correction is +21 to +32 mm on every oracle grasp: more is a misreading.
    max_rise_m: float = num(0.04, hi=0.2)
    redetect_rise_m: float = num(0.05, hi=0.3)  # open fingers this far above the grasp are clear of the peg
    # A peg read after the check lift this far both from where the lift would have taken it and
    # from where it was is a misreading: the tracker has lost it.
    lift_reading_tol_m: float = num(0.012, hi=0.1)
    lost_lift_gap_m: float = num(0.003, hi=0.05)  # a peg lost in the check lift is let go this high
    # An IK miss by more than this is distance, not a wrist limit (those miss by 1-6 mm).
    out_of_reach_m: float = num(0.020, hi=1.0)
    max_tilt_deg: float = num(30.0, hi=90.0)  # a peg tilted more than this on the table lies on its side
    # A peg the hand has just let go of is looked for only this near the hand (in the table plane).
    let_go_near_m: float = num(0.10, lo=0.01, hi=1.0)


@dataclass(frozen=True)
class AlignConfig(Section):
    """In-hand rotation (Algorithm 2) to beta0 and to beta_f, and the wrist's yaw alignment."""

    SECTION: typing.ClassVar[str] = "align"
    beta0_rad: float | None = num(None, hi=np.pi / 2)  # None: beta0_scale * atan(d_o / 2h) (paper eq. 5)
    beta0_scale: float = num(0.4, hi=1.0)  # fraction of the paper's beta0 used (the hand's range)
    beta_f_rad: float = num(np.radians(2.0), hi=np.pi / 2)  # the upright rotation stops below this tilt
    tol_rad: float = num(np.radians(1.5), hi=np.pi / 2)  # the tilt to beta0 stops within this
    max_actions: int = num(120, lo=1, hi=10000)
    max_ease_m: float = num(0.002, hi=0.02)  # a jammed upright rotation rises at most this far
    ease_step_m: float = num(0.00025, hi=0.005)  # ...by this per action
    # How fast the wrist turns a held peg to the hole's yaw: in 0.5 s for any turn, a pear's
    # tracked yaw was 47 deg off at the end of it; at 60 deg/s within 1.2 deg.
    yaw_rate_rad_s: float = num(np.radians(60.0), lo=1e-3, hi=10.0)
    yaw_tol_rad: float = num(np.radians(0.3), hi=np.pi)
    rescan_still_s: float = num(0.3, hi=5.0)  # the hand holds still this long before a tracker rescans
    # Where the tracker's scan of a held peg's own turn pins nothing down, the wrist turns the peg
    # to these views (deg about the vertical) and it scans there; (): never.
    own_turn_views_deg: tuple[float, ...] = num((), lo=-180.0, hi=180.0)


@dataclass(frozen=True)
class ApproachConfig(Section):
    """The planned move above the hole and the translation servo (Algorithm 3) down to delta_c."""

    SECTION: typing.ClassVar[str] = "approach"
    above_m: float = num(0.03, hi=0.3)  # where the planned move leaves M above the rim
    delta_c_m: float = num(0.001, lo=-0.02, hi=0.02)  # how far below the edge target M goes (compliance)
    gamma_m: float = num(0.0015, lo=1e-5, hi=0.02)  # xy alignment tolerance
    sigma_m: float = num(0.002, lo=1e-5, hi=0.02)  # step length
    # Stop stepping down where the tracked M lags the commanded descent by this: the edge rests on the top face.
    max_lag_m: float = num(0.0025, hi=INF)
    hole_block_margin_m: float = num(0.02, hi=0.2)  # the planner's box about the hole, beyond the peg's width


@dataclass(frozen=True)
class SpiralConfig(Section):
    """The coordinated spiral until seated (control.servo.spiral_insertion: what each does)."""

    SECTION: typing.ClassVar[str] = "spiral"
    amplitude_rad: float = num(0.01, hi=0.5)  # tendon pattern amplitude (about 1.5 deg of object roll)
    period_s: float = num(2.0, lo=0.1, hi=60.0)
    descend_m_s: float = num(0.004, lo=1e-5, hi=0.1)
    # ...and once the peg is descend_inside_in_m into the hole (None: as above).
    descend_inside_m_s: float | None = num(0.010, lo=1e-5, hi=0.1)
    descend_inside_in_m: float = num(0.003, hi=0.1)
    timeout_s: float = num(120.0, hi=3600.0)
    deadline_margin_s: float = num(5.0, hi=60.0)  # the spiral stops this long before the task's timeout
    action_s: float = num(0.2, lo=0.01, hi=5.0)
    centring_gain: float = num(0.2, hi=1.0)  # fraction of the tracked xy error the arm removes per action
    max_centring_step_m: float = num(0.001, hi=0.02)
    upright_gain_per_s: float = num(1.0, hi=20.0)  # hand rate per rad of tracked tilt
    max_preload_m: float = num(0.004, hi=0.05)  # the commanded descent runs at most this ahead of the tracked one
    hover_xy_m: float = num(0.0001, hi=0.01)  # on the rim and off by more than this: hover, centre, then push
    hover_tilt_rad: float = num(np.radians(1.5), hi=np.pi / 2)
    entered_m: float = num(0.0005, hi=0.02)
    backout_tilt_rad: float = num(np.radians(4.0), hi=np.pi / 2)  # an entered peg tilted past this backs out
    max_hover_s: float = num(20.0, hi=INF)  # hovering in all before it pushes regardless
    max_hover_round_s: float = num(10.0, hi=INF)  # ...for an outline that fits at any yaw (circles)
    stall_s: float = num(6.0, hi=600.0)  # an entered peg going no deeper for this long backs out
    # Inside the hole the hand servoes the tilt only while it reads more than this (inf: never).
    upright_inside_above_rad: float = num(INF, hi=INF)
    yaw_servo: bool = num(True, choices=(True, False))  # keep matching the hole's yaw with the arm
    yaw_gain: float = num(0.5, hi=1.0)
    max_yaw_step_rad: float = num(np.radians(0.5), hi=np.pi)
    max_yaw_turn_rad: float = num(np.radians(45.0), hi=2 * np.pi)  # the yaw servo's turn in all
    yaw_search_rad: float = num(0.0, hi=np.pi)  # swing the yaw target this far once pushed a while (0: off)
    yaw_search_after_s: float = num(20.0, hi=600.0)
    yaw_search_period_s: float = num(30.0, lo=0.1, hi=600.0)
    yaw_search_in_m: float = num(0.003, hi=0.1)
    rescan_every_s: float = num(8.0, lo=0.1, hi=600.0)  # a tracker that holds a held peg's yaw rescans it
    jam_wiggle_rad: float = num(0.0, hi=np.pi)  # a wedged peg's yaw target wiggles by this (0: off)
    jam_wiggle_after_s: float = num(3.0, hi=600.0)
    jam_wiggle_period_s: float = num(3.0, lo=0.1, hi=600.0)
    resume_when_straight: bool = num(True, choices=(True, False))
    hover_when_tilted: bool = num(True, choices=(True, False))
    hover_yaw_rad: float = num(float(np.radians(0.5)), hi=INF)  # on the rim and off in yaw by this: hover
    coarse_xy_m: float = num(0.00035, hi=INF)  # on the rim and read off by this: hover past max_hover_s
    max_coarse_hover_s: float = num(30.0, hi=INF)
    max_grip_offset_rad: float = num(0.5, hi=INF)  # each finger's command this near the grasp's
    seated_tol_m: float = num(0.001, hi=0.02)
    # A peg read seated, but not this near full depth, is pushed on while it still goes deeper.
    seated_sure_m: float = num(0.0005, hi=INF)
    seated_hold_s: float = num(0.5, hi=10.0)
    seated_still_s: float = num(1.0, hi=10.0)
    seated_max_extra_s: float = num(3.0, hi=60.0)
    inside_xy_m: float = num(0.005, hi=0.05)
    inside_tilt_rad: float = num(np.radians(6.0), hi=np.pi / 2)
    slipped_tilt_rad: float = num(np.radians(15.0), hi=np.pi)
    slipped_s: float = num(3.0, hi=60.0)
    # The peg has left the hand where, at the fingers' height, it moves in the hand by more than
    # left_hand_m in each of left_hand_windows windows of left_hand_s in a row.
    left_hand_m: float = num(0.004, hi=INF)
    left_hand_s: float = num(2.0, lo=0.1, hi=60.0)
    left_hand_windows: int = num(3, lo=1, hi=100)
    # At the spiral's timeout a peg read this far inside the hole is let go (inf: never).
    let_go_in_m: float = num(0.005, hi=INF)
    let_go_open_s: float = num(0.5, hi=5.0)  # the fingers open over this long
    let_go_wait_s: float = num(2.5, hi=30.0)  # ...and the peg is looked at for this long
    let_go_look_s: float = num(0.1, lo=0.01, hi=5.0)
    let_go_hold_s: float = num(0.5, hi=10.0)  # seated once it reads so for this long
    let_go_inside_m: float = num(0.002, hi=0.05)
    let_go_upright_deg: float = num(2.0, hi=90.0)
    # A peg lost deep in the hole (within lost_inside_within_s of a reading inside it) is let go too.
    lost_inside_xy_m: float = num(0.002, hi=0.05)
    lost_inside_tilt_rad: float = num(np.radians(3.0), hi=np.pi / 2)
    lost_inside_within_s: float = num(2.0, hi=60.0)
    lost_drop_s: float = num(1.0, hi=10.0)  # ...and has this long to fall before the tracker starts again


@dataclass(frozen=True)
class RecoveryConfig(Section):
    """Set the peg down, find it again and start over (a lost, dropped or slipped peg, a timeout)."""

    SECTION: typing.ClassVar[str] = "recovery"
    max_recoveries: int = num(2, hi=20)
    # A spiral that timed out is tried again from a fresh grasp only with this much time left.
    retry_min_s: float = num(70.0, hi=3600.0)
    # A peg hanging within this of the palm axis gets the grasp's own finger command back before the set-down.
    regrip_below_rad: float = num(np.radians(15.0), hi=np.pi)
    # A peg hanging further off is stood up about its lowest corner on the table (False: in the air).
    pivot_on_table: bool = num(True, choices=(True, False))
    clearance_m: float = num(0.01, hi=0.1)  # a peg set down is carried to its lowest corner this high
    open_s: float = num(0.5, hi=5.0)  # and let go over this long
    gap_m: float = num(0.003, hi=0.05)  # and lowered to this gap (tracked) before the fingers open
    pivot_press_m: float = num(0.001, hi=0.01)
    pivot_step_rad: float = num(float(np.radians(2.0)), lo=1e-4, hi=np.pi)
    pivot_step_s: float = num(0.2, lo=0.01, hi=5.0)
    pivot_done_rad: float = num(float(np.radians(2.0)), hi=np.pi)
    pivot_max_steps: int = num(30, hi=1000)
    pivot_loosen_rad: float = num(0.5, hi=3.0)  # each finger opened this much short of the grasp's command
    pivot_retreat_m: float = num(0.03, hi=0.2)  # and the hand backed off this far before it opens
    still_m: float = num(0.002, hi=0.1)  # a peg not re-detected is taken where tracked if it moves
    still_s: float = num(0.5, lo=0.01, hi=10.0)  # less than still_m over still_s


SECTIONS = {c.SECTION: c for c in (GraspConfig, AlignConfig, ApproachConfig, SpiralConfig, RecoveryConfig)}


@dataclass(frozen=True)
class InsertionConfig:
    """Hyper-parameters of Algorithm 1 (paper: beta0, beta_f, delta_c, gamma, sigma) by phase."""

    grasp: GraspConfig = field(default_factory=GraspConfig)
    align: AlignConfig = field(default_factory=AlignConfig)
    approach: ApproachConfig = field(default_factory=ApproachConfig)
    spiral: SpiralConfig = field(default_factory=SpiralConfig)
    recovery: RecoveryConfig = field(default_factory=RecoveryConfig)
    timeout_s: float = 300.0  # the task's time limit (simulated s)

    def __post_init__(self) -> None:
        if not 0.0 < self.timeout_s <= 3600.0:
            raise ConfigError(f"timeout_s = {self.timeout_s!r}: allowed range is (0, 3600]")
        for name, cls in SECTIONS.items():
            if not isinstance(getattr(self, name), cls):
                raise ConfigError(f"{name} must be a {cls.__name__}, not {type(getattr(self, name)).__name__}")

    def with_overrides(self, overrides: Mapping[str, Any] | None) -> InsertionConfig:
        """A copy with "section.field" (or "timeout_s") set to each value; strings are parsed
        as the field's type ("5", "inf", "true", "60,-60", "none")."""
        cfg = self
        for key, raw in (overrides or {}).items():
            cfg = _set(cfg, key, raw)
        return cfg

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def field_names() -> list[str]:
    """Every overridable key, "section.field"."""
    return ["timeout_s"] + [f"{s}.{f.name}" for s, c in SECTIONS.items() for f in dataclasses.fields(c)]


def _set(cfg: InsertionConfig, key: str, raw: Any) -> InsertionConfig:
    if not isinstance(key, str):
        raise ConfigError(f"override key {key!r}: expected 'section.field'")
    if key == "timeout_s":
        return dataclasses.replace(cfg, timeout_s=_parse(key, raw, float))
    section, _, name = key.partition(".")
    if section not in SECTIONS or not name:
        hint = difflib.get_close_matches(key, field_names(), n=1)
        raise ConfigError(f"unknown setting {key!r}: expected 'section.field' with section one of "
                          f"{', '.join(SECTIONS)}" + (f" (did you mean {hint[0]!r}?)" if hint else ""))
    sub = getattr(cfg, section)
    fields = {f.name: f for f in dataclasses.fields(sub)}
    if name not in fields:
        hint = difflib.get_close_matches(name, list(fields), n=3)
        raise ConfigError(f"unknown setting {key!r}: {section} has no field {name!r}"
                          + (f" (did you mean {', '.join(repr(f'{section}.{h}') for h in hint)}?)" if hint else
                             f"; its fields: {', '.join(fields)}"))
    hint = typing.get_type_hints(type(sub))[name]
    value = _parse(key, raw, hint)
    return dataclasses.replace(cfg, **{section: dataclasses.replace(sub, **{name: value})})


def _parse(key: str, raw: Any, hint: Any) -> Any:
    """raw as the field's type; strings from the command line are parsed."""
    optional = type(None) in typing.get_args(hint)
    base = base_type(hint)
    if isinstance(raw, str):
        text = raw.strip()
        if optional and text.lower() in ("none", "null"):
            return None
        try:
            if base is bool:
                if text.lower() not in ("true", "false", "1", "0", "yes", "no", "on", "off"):
                    raise ValueError(text)
                return text.lower() in ("true", "1", "yes", "on")
            if base is int:
                return int(text)
            if base is float:
                return float(text)
            if typing.get_origin(base) is tuple:
                return tuple(float(v) for v in text.split(",") if v.strip())
            if base is str:
                return text
        except ValueError:
            pass
        raise ConfigError(f"{key} = {raw!r}: expected {_type_name(hint)}")
    if base is float and isinstance(raw, (int, np.integer)) and not isinstance(raw, bool):
        return float(raw)
    if typing.get_origin(base) is tuple and isinstance(raw, (list, tuple)):
        return tuple(float(v) for v in raw)
    if base is bool and not isinstance(raw, bool):
        raise ConfigError(f"{key} = {raw!r}: expected true or false")
    return raw


def _type_name(hint: Any) -> str:
    base = base_type(hint)
    name = {bool: "true or false", int: "an integer", float: "a number (inf allowed)"}.get(
        base, "comma-separated numbers" if typing.get_origin(base) is tuple else str(base))
    return name + (" or none" if type(None) in typing.get_args(hint) else "")


def parse_assignments(items: list[str] | tuple[str, ...]) -> dict[str, str]:
    """["spiral.max_hover_s=5", ...] (the CLI's --set) as a dict, checked against the config."""
    out: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set {item!r}: expected section.field=value, e.g. spiral.max_hover_s=5")
        out[key.strip()] = value.strip()
    InsertionConfig().with_overrides(out)  # refuse a bad key or value now, not minutes into a trial
    return out
