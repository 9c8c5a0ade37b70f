"""handmodel (not built yet)."""
