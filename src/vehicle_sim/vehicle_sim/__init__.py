"""Lead and ego longitudinal vehicle simulation (lesson section 2)."""
