"""Normalized RLS powertrain diagnostics (lesson section 5)."""
