# Scania 144L530, 6x2, DSC14 V8 and GRS900R range-splitter transmission:
# the truck of Pettersson (1996), section 3.1.
#
# Printed in the thesis: r_w, m, A_a, c_w, the control limits -300..2300 Nm.
# NOT printed in the thesis, NOMINAL values that drvid fixes (README, "Default
# vehicle"): the 14 transmission ratios i_t and the final drive i_f.
# The physical inertias, frictions and stiffnesses below are starting values
# for fits, chosen so that gear 1 gives the lumped Model 1 set that reproduces
# the thesis's printed examples (J1 = 4.097 kg m^2, J2 = 7263 kg m^2,
# k = 70640 Nm/rad, c = 7332 Nm s/rad, b1 = 0.434, b2 = 202.6 Nm s/rad).
# Clutch and propeller-shaft values are typical for the class, not measured.
schema: drvid.vehicle/1
name: scania_144l530
description: Scania 144L530 truck, thesis section 3.1 (ratios nominal)

truck:
  r_w: 0.52          # m, wheel radius (printed)
  m: 24000.0         # kg, vehicle mass (printed)
  A_a: 9.0           # m^2, frontal area (printed)
  c_w: 0.6           # -, drag coefficient (printed)
  rho_a: 1.2         # kg/m^3, air density
  c_r1: 0.044        # m/s^2, rolling resistance, constant part (2.9); 3000 Nm total load ~ 2 % slope
  c_r2: 0.01         # 1/s, rolling resistance, speed part (2.9)
  g: 9.81            # m/s^2

ratios:
  # nominal (README, "Default vehicle"); gear 1 lumped ratio i = 16.41 * 3.63 = 59.57
  i_t: [16.41, 13.23, 10.67, 8.60, 6.94, 5.59, 4.51, 3.64, 2.93, 2.37, 1.91, 1.54, 1.24, 1.00]
  i_f: 3.63

physical:
  # inertias; transmission split per (6.1)-(6.2): J_t = i_t^2 J_t1 + J_t2 (6.11)
  J_m: 3.60          # kg m^2, engine and flywheel
  J_t1: 0.4792       # kg m^2, transmission input side (clutch disc, input shaft, countershaft)
  J_t2: 4.0          # kg m^2, transmission output side (output shaft, retarder rotor)
  J_f: 10.0          # kg m^2, final drive and differential, referred to its output (2.18)
  J_w: 773.2         # kg m^2, wheels and drive shafts; J2 = J_w + m r_w^2 (4.5)
  # viscous frictions; b_t = i_t^2 b_t1 + b_t2 (6.12)
  # most of the transmission's drag sits on the input side: with b_t2 large the
  # top gears would lose kilowatts to viscous friction
  b_t1: 0.4319       # Nm s/rad
  b_t2: 0.5          # Nm s/rad
  b_f: 2.0           # Nm s/rad
  b_w: 136.8         # Nm s/rad; b2 = b_w + c_w A_a rho_a r_w^3 + m c_r2 r_w^2 (4.5)
  # drive shafts (both, lumped), wheel side (2.22)
  k_d: 70640.0       # Nm/rad
  c_d: 7332.0        # Nm s/rad
  # propeller shaft, transmission-output side (2.27)
  k_p: 40000.0       # Nm/rad
  c_p: 100.0         # Nm s/rad
  # clutch, linear (2.39) and piecewise-linear damper springs (2.47)-(2.48)
  k_c: 15000.0       # Nm/rad
  c_c: 30.0          # Nm s/rad
  k_c1: 1500.0       # Nm/rad, soft stage
  k_c2: 15000.0      # Nm/rad, stiff stage
  theta_c1: 0.04     # rad, end of the soft stage
  theta_c2: 0.20     # rad, mechanical end stop
  # sensors and drive-shaft play (effects)
  alpha: 0.10        # s, transmission speed sensor filter (3.6)
  alpha_b: 0.01      # rad, drive-shaft backlash half width (2.53)

sensors:
  # inductive cog-wheel speed sensors: cogs per revolution (the transmission sensor
  # has fewer cogs, thesis section 3.2). Used to place each speed sample at the
  # instant it describes (a reading is on average one cog interval old); remove a
  # sensor's entry (or the section) to take the time stamps as they are.
  engine_speed: {cogs: 120}
  transmission_speed: {cogs: 40}
  wheel_speed: {cogs: 100}

engine:
  # DSC14: idle at 600 rpm, the governor ends near 2200 rpm (typical for the class)
  speed_range: [63.0, 230.0]   # rad/s

limits:
  u_min: -300.0      # Nm (section 5.2.1)
  u_max: 2300.0      # Nm

columns:
  # default log columns (docs/log-format.md): log column name and unit
  time: {column: time, unit: s}
  engine_speed: {column: engine_speed, unit: rad/s}
  transmission_speed: {column: transmission_speed, unit: rad/s}
  wheel_speed: {column: wheel_speed, unit: rad/s}
  engine_torque: {column: engine_torque, unit: Nm}
  friction_torque: {column: friction_torque, unit: Nm}
  gear: {column: gear, unit: '-'}
