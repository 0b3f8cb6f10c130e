# The supervised stack with a control-barrier-function filter in place of the staged partial
# braking (docs/safety.md, "The barrier filter"): acc-run --supervisor --params supervised barrier
# The warning, the take-over request and full braking are as in the staged response.
safety_supervisor:
  ros__parameters:
    cbf_rate_per_s: 8.0
