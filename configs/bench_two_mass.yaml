# A two-inertia motor bench: a motor (first inertia J1) drives a load flywheel
# (second inertia J2) through a flexible coupling (k, c), ratio 1. The motor
# current is the logged input; the torque constant turns it into N m. Both
# encoders read signed speeds (the bench reverses).
#
# The plant values are STARTING values of a fit (and the values of the sample
# log data/bench1.csv, made by scripts/make_bench_data.py); a fit estimates them.
schema: drvid.vehicle/1
kind: bench
name: bench_two_mass
description: two-inertia motor bench with a flexible coupling, ratio 1

plant:
  ratio: 1.0        # -, motor speed / load speed (a gearbox between them: its ratio)
  J1: 0.012         # kg m^2, motor side: rotor, hub, coupling half
  J2: 0.020         # kg m^2, load side: flywheel, coupling half
  k: 150.0          # N m/rad, coupling stiffness
  c: 0.05           # N m s/rad, coupling damping
  b1: 0.002         # N m s/rad, viscous friction on J1 (bearings)
  b2: 0.002         # N m s/rad, viscous friction on J2
  F_c1: 0.0         # N m, Coulomb friction on J1 (effect coulomb_friction); 0: none known
  F_c2: 0.0         # N m, Coulomb friction on J2
  alpha: 0.005      # s, time constant of a filtered speed signal (transmission_sensor_lag)
  alpha_b: 0.001    # rad, coupling backlash half width (drive_shaft_backlash)

torque:
  unit: A           # unit of the logged input column
  scale: 0.8        # N m per A: the motor's torque constant

limits:
  u_min: -4.0       # N m, input range (after the torque scale)
  u_max: 4.0

speed_limit: 400.0  # rad/s: |speed| above this is implausible (a wrong unit or column)
model: model1       # the model `drvid fit` fits unless --model is given

columns:
  # by place: motor_speed (J1), shaft_input_speed (J1 / ratio, optional), load_speed
  # (J2), torque; a log without shaft_input_speed is fitted on the two others
  time: {column: time, unit: s}
  motor_speed: {column: motor_speed, unit: rad/s}
  load_speed: {column: load_speed, unit: rad/s}
  torque: {column: motor_current, unit: A}
