"""The controller's settings: one source, validated, overridable by name (tightfit run --set)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tightfit.control.config import (
    SECTIONS,
    InsertionConfig,
    SpiralConfig,
    field_names,
    parse_assignments,
)
from tightfit.errors import ConfigError, TightfitError
from tightfit.tasks.insertion import TASKS, default_config


def test_overrides_set_nested_fields_and_parse_strings() -> None:
    cfg = InsertionConfig().with_overrides({"spiral.max_hover_s": "5", "grasp.axis": "narrow",
                                            "spiral.yaw_servo": "false", "align.own_turn_views_deg": "30,-30",
                                            "align.beta0_rad": "none", "recovery.max_recoveries": "1",
                                            "timeout_s": 200})
    assert cfg.spiral.max_hover_s == 5.0 and isinstance(cfg.spiral.max_hover_s, float)
    assert cfg.grasp.axis == "narrow" and cfg.spiral.yaw_servo is False
    assert cfg.align.own_turn_views_deg == (30.0, -30.0) and cfg.align.beta0_rad is None
    assert cfg.recovery.max_recoveries == 1 and cfg.timeout_s == 200.0
    assert InsertionConfig().spiral.max_hover_s == 20.0  # a copy: the default is untouched
    assert InsertionConfig().with_overrides({"spiral.let_go_in_m": "inf"}).spiral.let_go_in_m == np.inf


@pytest.mark.parametrize("key, value, words", [
    ("spiral.max_hover", "5", ["spiral.max_hover", "spiral.max_hover_s"]),  # a typo: the near names
    ("spirl.max_hover_s", "5", ["spirl.max_hover_s", "grasp", "spiral"]),  # no such section
    ("spiral.max_hover_s", "soon", ["spiral.max_hover_s", "'soon'", "number"]),  # not a number
    ("spiral.max_hover_s", "-1", ["spiral.max_hover_s", "-1", "range"]),  # out of range
    ("grasp.axis", "diagonal", ["grasp.axis", "'diagonal'", "pi_1", "narrow"]),  # not a choice
    ("spiral.yaw_servo", "maybe", ["spiral.yaw_servo", "true or false"]),
    ("recovery.max_recoveries", "1.5", ["recovery.max_recoveries", "integer"]),
    ("timeout_s", "0", ["timeout_s", "range"]),
])
def test_a_bad_key_or_value_is_refused_with_a_message_naming_it(key, value, words) -> None:
    with pytest.raises(ConfigError) as err:
        InsertionConfig().with_overrides({key: value})
    for word in words:
        assert word in str(err.value), str(err.value)
    assert isinstance(err.value, TightfitError) and isinstance(err.value, ValueError)


def test_a_config_made_directly_is_validated_too() -> None:
    with pytest.raises(ConfigError, match="spiral.period_s"):
        SpiralConfig(period_s=0.0)
    with pytest.raises(ConfigError, match="spiral.amplitude_rad"):
        SpiralConfig(amplitude_rad=float("nan"))
    with pytest.raises(ConfigError, match="SpiralConfig"):
        InsertionConfig(spiral=InsertionConfig().grasp)


def test_cli_assignments_are_checked_before_any_trial() -> None:
    assert parse_assignments(["spiral.max_hover_s=5", "grasp.axis = narrow"]) == {
        "spiral.max_hover_s": "5", "grasp.axis": "narrow"}
    with pytest.raises(ConfigError, match="section.field=value"):
        parse_assignments(["spiral.max_hover_s"])
    with pytest.raises(ConfigError, match="spiral.max_hover_z"):
        parse_assignments(["spiral.max_hover_z=5"])


def test_default_config_refuses_an_unknown_task_and_lists_the_valid_ones() -> None:
    with pytest.raises(ConfigError) as err:
        default_config("typo")
    assert "'typo'" in str(err.value) and all(t in str(err.value) for t in TASKS)
    assert default_config("hexagon", user_outline=True) == InsertionConfig()  # a user's own peg: the generic numbers


def test_every_default_is_valid_and_every_field_is_overridable() -> None:
    for task in TASKS:
        cfg = default_config(task)
        for key in field_names():
            section, _, name = key.partition(".")
            value = getattr(cfg, section) if not name else getattr(getattr(cfg, section), name)
            assert cfg.with_overrides({key: value}) == cfg, key  # setting a field to itself changes nothing
    assert len(field_names()) == 1 + sum(len(dataclasses.fields(c)) for c in SECTIONS.values())


def test_only_the_pear_and_the_rectangle_have_numbers_of_their_own() -> None:
    base = InsertionConfig()
    assert default_config("large_circle") == default_config("small_circle") == default_config("triangle") == base
    assert default_config("rectangle") == base.with_overrides({"grasp.axis": "narrow", "spiral.max_hover_s": 10.0})
    pear = default_config("pear")
    assert pear.grasp == base.grasp and pear.approach == base.approach and pear.recovery == base.recovery
    assert pear.spiral.yaw_search_rad == pytest.approx(np.radians(15.0))


def test_a_trial_runs_with_its_overrides_and_records_them() -> None:
    from tightfit.errors import Outcome
    from tightfit.experiments.trial import run_trial

    r = run_trial("large_circle", 0, tracker="oracle", overrides={"timeout_s": "3"})
    assert r.outcome is Outcome.TIMEOUT and 3.0 <= r.total_s < 4.0, r  # the watchdog took the override
    assert r.overrides == {"timeout_s": "3"} and r.to_dict()["overrides"] == {"timeout_s": "3"}
    assert r.to_dict()["outcome"] == "timeout" and r.reason == "timeout"


def test_the_cli_refuses_a_bad_setting_before_any_trial() -> None:
    from typer.testing import CliRunner

    from tightfit.cli import app

    result = CliRunner().invoke(app, ["run", "--quiet", "--set", "spiral.max_hover=5"])
    assert result.exit_code == 2
    assert "spiral.max_hover_s" in result.output  # the near names, to fix the typo
    result = CliRunner().invoke(app, ["run", "--quiet", "--set", "spiral.max_hover_s=-1"])
    assert result.exit_code == 2 and "allowed range" in result.output
    result = CliRunner().invoke(app, ["settings", "--object", "pear", "--json"])
    assert result.exit_code == 0 and '"spiral.yaw_search_rad": 0.26' in result.output
