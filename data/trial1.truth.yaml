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
  seed: 1
  duration_s: 120.0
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
      time_s: [1.475765, 4.477236, 7.509375, 9.913352, 12.715956, 15.042595, 17.26442, 19.714469, 21.368115,
        24.981882, 26.866621, 28.840471, 30.540752, 33.124795, 36.298741, 38.980908, 42.166266, 45.954475,
        49.238491, 51.415264, 55.260414, 56.801203, 59.019264, 60.597665, 64.511386, 67.019394, 70.634202,
        74.211569, 77.750046, 80.215907, 81.999604, 84.217464, 86.477501, 89.252701, 92.022603, 93.833772,
        95.446983, 98.795961, 102.042487, 104.778739, 108.213555, 112.200652, 115.046042, 117.538417]
      level_Nm: [258.189, 20.327, 268.789, 56.357, 271.315, 86.347, 280.307, 0.0, 242.107, 24.678, 198.994,
        98.994, 278.023, 40.396, 311.435, 70.118, 188.269, 88.269, 333.616, 54.445, 286.556, 92.682, 251.108,
        103.645, 327.783, 25.087, 269.726, 52.329, 341.493, 8.393, 228.027, 114.088, 251.067, 4.79, 374.251,
        0.0, 189.546, 89.546, 272.084, 60.781, 257.367, 97.409, 286.628, 54.677]
      ramp_s: [0.245078, 0.396022, 0.360842, 0.36008, 0.358496, 0.282327, 0.257433, 0.213654, 0.26892,
        0.346951, 0.280751, 0.230727, 0.211062, 0.39273, 0.27594, 0.25187, 0.247402, 0.213507, 0.379955,
        0.266529, 0.241581, 0.236116, 0.253802, 0.238159, 0.259889, 0.363003, 0.326131, 0.336597, 0.386956,
        0.23296, 0.361985, 0.399154, 0.366295, 0.312207, 0.234362, 0.227562, 0.339833, 0.331388, 0.394123,
        0.207, 0.250762, 0.392616, 0.286949, 0.381843]
