# True parameters of a synthetic drive (drvid simulate); the synthetic: section
# holds the seed and the settings that regenerate the log.
schema: drvid.params/1
model: model1
effects: [transmission_sensor_lag]
vehicle: scania_144l530
gear: 2
ratios: {i_t: 13.23, i_f: 3.63}
parameters:
  J1: {value: 4.106388624763085, unit: kg m^2, fixed: false}
  J2: {value: 7262.8, unit: kg m^2, fixed: false}
  k: {value: 70640.0, unit: Nm/rad, fixed: false}
  c: {value: 7332.0, unit: Nm s/rad, fixed: false}
  b1: {value: 0.4356237614634672, unit: Nm s/rad, fixed: false}
  b2: {value: 202.60713984000003, unit: Nm s/rad, fixed: false}
  alpha: {value: 0.1, unit: s, fixed: false}
load: {value: 549.12, unit: Nm}
road_slope_percent: 0.0
initial_state:
  names: [drive_shaft_torsion, theta_m_dot, theta_w_dot, transmission_sensor]
  values: [0.014940192945917235, 120.00000000000001, 2.498703797405096, 9.0702947845805]
software: {drvid: 0.1.0}
synthetic:
  seed: 12
  duration_s: 30.0
  initial_wheel_speed: 2.498703797405096
  initial_fuel_torque: 164.25043549342982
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
      time_s: [1.164116, 3.745335, 7.671305, 10.453564, 13.418663, 15.833133, 19.414081, 21.759332, 24.546936,
        27.60602]
      level_Nm: [282.958, 59.261, 346.681, 8.645, 262.284, 58.872, 405.352, 0.0, 258.665, 63.259]
      ramp_s: [0.389736, 0.226589, 0.285629, 0.357252, 0.379202, 0.343762, 0.276647, 0.262382, 0.227829,
        0.325357]
  drive:
    gears: [2, 3, 4, 5, 6, 5]
    stretch_s: 30.0
    idle_s: 8.0
    launch_s: 4.0
    shift_s: 1.5
  recording:
    format: mf4, raw J1939 frames
    reference_torque_Nm: 2400.0
    reference_sent: true
    messages: {EEC1: '20 ms, SA 0x00', EEC3: '250 ms, SA 0x00', ETC1: '10 ms, SA 0x03', ETC2: '100 ms,
        SA 0x03', CCVS1: '100 ms, SA 0x17'}
segments:
- gear: 2
  start: 12.0
  end: 41.997
  parameters: {J1: 4.106388624763085, J2: 7262.8, k: 70640.0, c: 7332.0, b1: 0.4356237614634672, b2: 202.60713984000003,
    alpha: 0.1}
  load: 549.12
- gear: 3
  start: 43.497
  end: 73.437
  parameters: {J1: 4.121000174084199, J2: 7262.8, k: 70640.0, c: 7332.0, b1: 0.437624963243904, b2: 202.60713984000003,
    alpha: 0.1}
  load: 549.12
- gear: 4
  start: 74.937
  end: 104.902
  parameters: {J1: 4.143544292040218, J2: 7262.8, k: 70640.0, c: 7332.0, b1: 0.4407126117882491, b2: 202.60713984000003,
    alpha: 0.1}
  load: 549.12
- gear: 5
  start: 106.402
  end: 136.373
  parameters: {J1: 4.178007062580341, J2: 7262.8, k: 70640.0, c: 7332.0, b1: 0.445432642241421, b2: 202.60713984000003,
    alpha: 0.1}
  load: 549.12
- gear: 6
  start: 137.873
  end: 167.836
  parameters: {J1: 4.231494182343711, J2: 7262.8, k: 70640.0, c: 7332.0, b1: 0.4527582527532524, b2: 202.60713984000003,
    alpha: 0.1}
  load: 549.12
- gear: 5
  start: 169.336
  end: 199.297
  parameters: {J1: 4.178007062580341, J2: 7262.8, k: 70640.0, c: 7332.0, b1: 0.445432642241421, b2: 202.60713984000003,
    alpha: 0.1}
  load: 549.12
