"""tasks (not built yet)."""
