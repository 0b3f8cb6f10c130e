"""Shared helpers of the ACC stack (one place, used by every node package)."""
