"""tightfit: vision-driven, compliance-enabled precision insertion."""

__version__ = "0.1.0"
