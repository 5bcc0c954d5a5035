# True parameters of a synthetic drive (drvid simulate); the synthetic: section
# holds the seed and the settings that regenerate the log.
schema: drvid.params/1
model: model1
effects: [transmission_sensor_lag]
vehicle: scania_144l530
gear: 5
ratios: {i_t: 6.94, i_f: 3.63}
parameters:
  J1: {value: 4.178007062580341, unit: kg m^2, fixed: false}
  J2: {value: 7262.8, unit: kg m^2, fixed: false}
  k: {value: 70640.0, unit: Nm/rad, fixed: false}
  c: {value: 7332.0, unit: Nm s/rad, fixed: false}
  b1: {value: 0.445432642241421, unit: Nm s/rad, fixed: false}
  b2: {value: 202.60713984000003, unit: Nm s/rad, fixed: false}
  alpha: {value: 0.1, unit: s, fixed: false}
load: {value: 549.12, unit: Nm}
road_slope_percent: 0.0
initial_state:
  names: [drive_shaft_torsion, theta_m_dot, theta_w_dot, transmission_sensor]
  values: [0.021435654356802076, 120.0, 4.763379141162741, 17.29106628242075]
software: {drvid: 0.1.0}
synthetic:
  seed: 2
  duration_s: 120.0
  initial_wheel_speed: 4.763379141162741
  initial_fuel_torque: 203.55840335299885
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
      time_s: [1.926321, 3.974188, 7.749099, 9.378944, 12.756215, 15.857709, 18.494092, 21.441713, 23.963144,
        27.241616, 29.362529, 31.669594, 34.08495, 37.172089, 39.10421, 40.790897, 44.354821, 48.336841,
        52.087033, 55.114476, 56.72483, 58.931196, 61.599876, 64.342788, 68.056376, 69.591129, 71.850128,
        75.714375, 79.001083, 81.414207, 84.711588, 86.245923, 88.261518, 92.007505, 93.831327, 95.678533,
        98.713179, 100.581339, 104.140753, 106.670497, 109.364492, 111.16555, 114.987345, 118.319165]
      level_Nm: [421.553, 55.301, 485.998, 29.105, 324.408, 55.263, 522.207, 0.0, 228.382, 0.0, 562.858,
        0.0, 460.754, 0.0, 426.689, 0.0, 424.946, 0.0, 374.029, 0.0, 574.097, 0.0, 428.355, 42.626, 627.962,
        0.0, 371.166, 0.0, 453.937, 0.0, 654.803, 0.0, 285.069, 0.0, 636.079, 0.0, 484.384, 0.0, 326.262,
        73.015, 721.81, 0.0, 261.229, 0.0]
      ramp_s: [0.365192, 0.385671, 0.261118, 0.263062, 0.319069, 0.35457, 0.323235, 0.358852, 0.36766,
        0.380793, 0.207659, 0.308758, 0.209352, 0.287306, 0.241718, 0.3414, 0.282841, 0.339399, 0.268236,
        0.286107, 0.283525, 0.380772, 0.322467, 0.275924, 0.339329, 0.372101, 0.344157, 0.371133, 0.32512,
        0.340581, 0.375486, 0.206502, 0.350196, 0.308859, 0.233869, 0.348457, 0.266805, 0.221346, 0.384896,
        0.396964, 0.36824, 0.371355, 0.325024, 0.248002]
