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
load: {value: 19891.707461888633, unit: Nm}
road_slope_percent: 16.0
initial_state:
  names: [drive_shaft_torsion, theta_m_dot, theta_w_dot, transmission_sensor]
  values: [0.2952548426621338, 120.0, 4.763379141162741, 17.29106628242075]
software: {drvid: 0.1.0}
synthetic:
  seed: 3
  duration_s: 120.0
  initial_wheel_speed: 4.763379141162741
  initial_fuel_torque: 971.3590504536345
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
      time_s: [1.100336, 4.181621, 7.651908, 9.87489, 12.327435, 15.296736, 19.270556, 22.079915, 23.953764,
        27.27978, 29.946836, 33.18681, 35.434987, 38.165005, 39.826342, 43.417482, 45.040889, 46.627157,
        49.773964, 51.999992, 54.874237, 57.322458, 60.121744, 62.151798, 65.604356, 67.478344, 70.685268,
        73.635566, 77.453836, 80.553511, 83.558039, 86.262921, 88.038026, 90.16606, 91.953867, 93.88381,
        95.984735, 97.814248, 101.505197, 105.38988, 108.357623, 111.91927, 114.21844, 116.825762]
      level_Nm: [1113.375, 780.742, 1274.05, 819.07, 1218.002, 792.12, 1176.402, 582.027, 1184.08, 764.226,
        1042.258, 730.902, 1251.259, 647.848, 1226.294, 246.895, 1707.717, 630.287, 1206.5, 794.63, 1309.384,
        622.004, 1570.074, 788.842, 1055.711, 802.196, 1276.896, 795.624, 1221.79, 697.543, 1361.6, 412.804,
        1139.597, 730.888, 1243.874, 816.994, 1352.892, 705.417, 1167.371, 815.92, 1121.57, 730.601, 1229.807,
        710.619]
      ramp_s: [0.382758, 0.224575, 0.205151, 0.237988, 0.289431, 0.386742, 0.308335, 0.342257, 0.205711,
        0.383938, 0.396386, 0.294624, 0.293452, 0.385332, 0.29676, 0.232003, 0.378117, 0.292557, 0.235069,
        0.300418, 0.394123, 0.261524, 0.271289, 0.304571, 0.378584, 0.252857, 0.33468, 0.386876, 0.247253,
        0.278734, 0.299646, 0.369711, 0.343533, 0.228033, 0.204607, 0.234155, 0.350189, 0.355421, 0.325497,
        0.355238, 0.34231, 0.334185, 0.32016, 0.362388]
