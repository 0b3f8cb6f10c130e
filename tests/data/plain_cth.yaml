# The supervised stack's ACC without its kinematic braking: the lesson's linear CTH law alone,
# which runs into a lead braking at 6 m/s^2 (tests/test_emergency_braking.py, collisions).
acc_outer:
  ros__parameters:
    kinematic_braking: false
