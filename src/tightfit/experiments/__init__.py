"""Experiments: trial runners, results, tables, plots and videos."""
