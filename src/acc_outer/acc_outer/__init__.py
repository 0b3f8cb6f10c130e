"""Constant-time-headway ACC outer loop (lesson section 3)."""
