# True parameters of a synthetic drive (drvid simulate); the synthetic: section
# holds the seed and the settings that regenerate the log.
schema: drvid.params/1
model: model1
effects: [transmission_sensor_lag]
vehicle: scania_144l530
gear: 1
ratios: {i_t: 16.41, i_f: 3.63}
parameters:
  J1: {value: 4.096872165384562, unit: kg m^2, fixed: false}
  J2: {value: 7262.8, unit: kg m^2, fixed: false}
  k: {value: 70640.0, unit: Nm/rad, fixed: false}
  c: {value: 7332.0, unit: Nm s/rad, fixed: false}
  b1: {value: 0.43432038459129424, unit: Nm s/rad, fixed: false}
  b2: {value: 202.60713984000003, unit: Nm s/rad, fixed: false}
  alpha: {value: 0.1, unit: s, fixed: false}
load: {value: 549.12, unit: Nm}
road_slope_percent: 0.0
initial_state:
  names: [drive_shaft_torsion, theta_m_dot, theta_w_dot, transmission_sensor]
  values: [0.013551400418879067, 119.99999999999999, 2.01449428639058, 7.312614259597805]
software: {drvid: 0.1.0}
synthetic:
  seed: 11
  duration_s: 60.0
  initial_wheel_speed: 2.01449428639058
  initial_fuel_torque: 158.18858623535618
  simulation: {method: rk4, rate_hz: 1000.0, input: 'u = engine_torque - friction_torque, fixed point
      with the simulated engine speed', start: stationary point of the initial wheel speed and load}
  friction:
    formula: M_fr:m = sum_k f_k omega_m^k
    coefficients: [60.0, 0.25]
    units: Nm, Nm s/rad, Nm s^2/rad^2, ...
  sensors:
    engine: {cogs: 120, noise_std: 0.3, quantum: 0.01, measures: theta_m (flywheel)}
    transmission: {cogs: 40, noise_std: 0.04, quantum: 0.01, measures: theta_m / i_t (transmission output
        shaft)}
    wheel: {cogs: 100, noise_std: 0.005, quantum: 0.001, measures: theta_w (driven wheel)}
    cog_measurement: mean speed over the last complete cog interval
    transmission_filter: 1/(1 + alpha s) applied to the cog signal at the simulation rate
    units: noise_std and quantum in rad/s
  logger:
    interval_s: [0.05, 0.11]
    clock_s: 0.001
  accelerator:
    step_interval_s: [1.5, 4.0]
    ramp_time_s: [0.2, 0.4]
    initial_hold_s: [1.0, 2.0]
    speed_band: [0.7, 1.4]
    min_step_Nm: 100.0
    steps:
      time_s: [1.806951, 4.387755, 6.528876, 10.34743, 12.128236, 15.017902, 16.783091, 19.881079, 21.528624,
        23.441926, 25.216452, 28.391987, 29.975223, 32.381516, 34.455609, 37.562978, 39.211516, 40.719094,
        44.042858, 46.803819, 50.635819, 53.041766, 54.616551, 57.12072, 59.270738]
      level_Nm: [258.189, 0.0, 244.979, 0.0, 238.035, 14.862, 261.114, 0.0, 232.069, 0.0, 260.535, 20.281,
        312.378, 37.983, 257.369, 0.0, 253.55, 72.621, 285.579, 90.546, 227.594, 57.026, 214.044, 114.044,
        278.374]
      ramp_s: [0.337383, 0.391318, 0.257272, 0.243984, 0.390928, 0.248409, 0.376862, 0.305639, 0.285698,
        0.392803, 0.324051, 0.256929, 0.28306, 0.288179, 0.362951, 0.222937, 0.35556, 0.341282, 0.231523,
        0.391358, 0.239056, 0.208518, 0.250279, 0.205518, 0.391704]
  recording:
    format: mf4, raw J1939 frames
    reference_torque_Nm: 2400.0
    reference_sent: true
    messages: {EEC1: '20 ms, SA 0x00', EEC3: '250 ms, SA 0x00', ETC1: '10 ms, SA 0x03', ETC2: '100 ms,
        SA 0x03', CCVS1: '100 ms, SA 0x17'}
