"""Insertion tasks: the paper's five pegs with their holes, and their hyper-parameters."""
from tightfit.tasks.insertion import TASKS, InsertionConfig, default_config

__all__ = ["TASKS", "InsertionConfig", "default_config"]
