"""Direct adaptive torque-domain inner loop (lesson sections 4 and 7)."""
