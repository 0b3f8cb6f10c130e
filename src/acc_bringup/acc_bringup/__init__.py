"""Bring-up of the ACC graph: entry script, run monitor, offline closed loop."""
