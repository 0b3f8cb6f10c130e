"""Independent safety supervisor of the ACC command path (lesson section 6.2)."""
