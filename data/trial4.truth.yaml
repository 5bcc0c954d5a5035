# True parameters of a synthetic drive (drvid simulate); the synthetic: section
# holds the seed and the settings that regenerate the log.
schema: drvid.params/1
model: model1
effects: [transmission_sensor_lag]
vehicle: scania_144l530
gear: 8
ratios: {i_t: 3.64, i_f: 3.63}
parameters:
  J1: {value: 4.438373396879492, unit: kg m^2, fixed: false}
  J2: {value: 7262.8, unit: kg m^2, fixed: false}
  k: {value: 70640.0, unit: Nm/rad, fixed: false}
  c: {value: 7332.0, unit: Nm s/rad, fixed: false}
  b1: {value: 0.4810924864040352, unit: Nm s/rad, fixed: false}
  b2: {value: 202.60713984000003, unit: Nm s/rad, fixed: false}
  alpha: {value: 0.1, unit: s, fixed: false}
load: {value: 549.12, unit: Nm}
road_slope_percent: 0.0
initial_state:
  names: [drive_shaft_torsion, theta_m_dot, theta_w_dot, transmission_sensor]
  values: [0.03382167392990002, 120.00000000000001, 9.081827263645446, 32.967032967032964]
software: {drvid: 0.1.0}
synthetic:
  seed: 4
  duration_s: 120.0
  initial_wheel_speed: 9.081827263645446
  initial_fuel_torque: 328.5474824698478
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
      time_s: [1.977465, 5.934856, 9.285788, 11.400252, 13.707003, 17.69801, 20.241334, 22.66277, 26.661972,
        30.302993, 32.04882, 35.975906, 38.637352, 42.16114, 45.673789, 47.299071, 49.637234, 53.55022,
        57.277067, 60.833455, 63.830033, 66.227476, 68.284339, 70.577429, 72.345713, 74.344618, 76.062978,
        78.131148, 80.582721, 82.555916, 84.436109, 86.916646, 90.306442, 92.181407, 96.009255, 97.899178,
        99.535899, 101.520643, 104.21859, 106.746337, 108.679655, 112.640736, 114.491642, 117.353955]
      level_Nm: [580.986, 0.0, 1064.093, 0.0, 535.138, 0.0, 659.339, 0.0, 810.233, 0.0, 516.832, 0.0,
        635.129, 0.0, 1319.352, 0.0, 614.999, 0.0, 629.464, 0.0, 1156.408, 0.0, 426.845, 0.0, 1021.566,
        0.0, 843.274, 0.0, 628.225, 0.0, 697.802, 0.0, 1194.75, 0.0, 499.482, 0.0, 987.905, 0.0, 1006.982,
        0.0, 492.585, 0.0, 544.806, 0.0]
      ramp_s: [0.314747, 0.371294, 0.249621, 0.281255, 0.34642, 0.24245, 0.248186, 0.337403, 0.263019,
        0.387915, 0.24144, 0.238559, 0.35889, 0.327786, 0.324242, 0.259821, 0.258653, 0.307284, 0.330631,
        0.304444, 0.398647, 0.211743, 0.374946, 0.306513, 0.388839, 0.33816, 0.246465, 0.24937, 0.311523,
        0.288218, 0.245173, 0.386667, 0.23984, 0.331053, 0.204499, 0.30115, 0.253954, 0.284098, 0.23149,
        0.254863, 0.262176, 0.323064, 0.304371, 0.221212]
