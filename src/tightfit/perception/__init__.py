"""perception (not built yet)."""
