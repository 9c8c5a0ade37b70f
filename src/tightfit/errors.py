"""The exceptions of tightfit, and the outcomes a trial can end with.

`TightfitError` is the base of every error the package raises on purpose. Below it:
- `ConfigError` and the other input errors (a `ValueError` too): bad input, refused at once
  with a message naming what was wrong;
- `TrialFailure` (a `RuntimeError` too): something in a trial went wrong that a controller may
  recover from (a lost track, an unreachable pose, a dropped peg). The trial runner turns each
  into the `Outcome` its class names; anything else that escapes a trial is a bug (`Outcome.ERROR`).
"""
from __future__ import annotations

from enum import Enum


class Outcome(str, Enum):
    """How a trial ended. The first three are the controller's own view; the evaluator (ground
    truth) decides SUCCESS, NOT_SEATED and DROP."""

    SEATED = "seated"  # the tracker saw the peg seated (the evaluator then says success or not_seated)
    SPIRAL_TIMEOUT = "spiral_timeout"
    LOST_IN_HOLE = "lost_in_hole"  # let go deep in the hole after the tracker lost it there, not seen seated
    SUCCESS = "success"
    NOT_SEATED = "not_seated"
    TIMEOUT = "timeout"  # the task's time limit
    TRACKER_LOST = "tracker_lost"
    DROP = "drop"
    SLIPPED = "slipped"
    SIM_ERROR = "sim_error"
    UNREACHABLE = "unreachable"
    ABORTED = "aborted"
    INIT_FAILED = "init_failed"
    ERROR = "error"  # a bug: an exception that is no TrialFailure

    def __str__(self) -> str:
        return self.value


class TightfitError(Exception):
    """Base of every error tightfit raises on purpose."""


class ConfigError(TightfitError, ValueError):
    """A setting that does not exist or a value out of its range."""


class TrialFailure(TightfitError, RuntimeError):
    """A failure inside a trial that a controller may recover from; `outcome` is how a trial
    ended by it is reported, `with_message` whether the message goes with it."""

    outcome: Outcome = Outcome.ERROR
    with_message: bool = True

    def reason(self) -> str:
        return f"{self.outcome.value}: {self}" if self.with_message else self.outcome.value
