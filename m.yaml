# drvid fit: model1+transmission_sensor_lag+cog_wheel_averaging on /work/main/data/trial1.csv
schema: drvid.params/1
model: model1
effects: [transmission_sensor_lag, cog_wheel_averaging]
vehicle: scania_144l530
gear: 1
ratios: {i_t: 16.41, i_f: 3.63}
parameters:
  J1: {value: 4.1043444199497605, std: 0.017468691309122285, unit: kg m^2, fixed: false}
  J2: {value: 7230.711638986481, std: 54.36755430993753, unit: kg m^2, fixed: false}
  k: {value: 70572.41790033023, std: 408.89136752399867, unit: Nm/rad, fixed: false}
  c: {value: 7303.115147771713, std: 83.92193080252359, unit: Nm s/rad, fixed: false}
  b1: {value: 0.4307271311867297, std: 0.03065872934187315, unit: Nm s/rad, fixed: false}
  b2: {value: 226.89476157869746, std: 108.40046332702676, unit: Nm s/rad, fixed: false, flag: poorly
      determined (relative std > 20 %)}
  alpha: {value: 0.1030976242418049, std: 0.004669355083549603, unit: s, fixed: false}
  cogs_engine: {value: 83.15918255870824, std: 186.66729030601306, unit: 1/rev, fixed: false, flag: poorly
      determined (relative std > 20 %)}
  cogs_transmission: {value: 46.01576757133579, std: 10.423975018107079, unit: 1/rev, fixed: false, flag: poorly
      determined (relative std > 20 %)}
  cogs_wheel: {value: 100.52613545149231, std: 3.333107166447403, unit: 1/rev, fixed: false}
load: {value: 525.4856391829097, std: 15.440503060850931, unit: Nm}
road_slope_percent: -0.019304576421133906
initial_state:
  names: [drive_shaft_torsion, theta_m_dot, theta_w_dot, transmission_sensor]
  values: [0.014862844750156236, 120.09877696362874, 2.0150414754377075, 7.315631572602595]
fit:
  estimation:
    cost: 2239.660898543725
    cost_per_sample: 0.3735258336463851
    nrmse_fit_percent: {engine_speed: 98.49371864891441, transmission_speed: 96.74734823998368, wheel_speed: 98.39770932755967}
  validation:
    cost: 2719.7126159262752
    cost_per_sample: 0.4535878278729612
    nrmse_fit_percent: {engine_speed: 98.52008215128501, transmission_speed: 96.80903230222033, wheel_speed: 98.3893454139071}
correlation:
  names: [J1, J2, k, c, b1, b2, alpha, cogs_engine, cogs_transmission, cogs_wheel]
  matrix:
  - [1.0, -0.9689, -0.8113, -0.4635, 0.2962, -0.3075, -0.2437, 0.4052, -0.1181, 0.0423]
  - [-0.9689, 1.0, 0.8376, 0.4734, -0.298, 0.3065, 0.1913, -0.3917, 0.068, -0.0204]
  - [-0.8113, 0.8376, 1.0, 0.2803, -0.4259, 0.436, 0.232, -0.4381, 0.0937, -0.1541]
  - [-0.4635, 0.4734, 0.2803, 1.0, 0.4162, -0.4123, -0.182, 0.1119, -0.1459, -0.1815]
  - [0.2962, -0.298, -0.4259, 0.4162, 1.0, -0.9977, -0.4243, 0.5943, -0.2323, -0.3129]
  - [-0.3075, 0.3065, 0.436, -0.4123, -0.9977, 1.0, 0.431, -0.6102, 0.2337, 0.2953]
  - [-0.2437, 0.1913, 0.232, -0.182, -0.4243, 0.431, 1.0, -0.3005, 0.9427, 0.0877]
  - [0.4052, -0.3917, -0.4381, 0.1119, 0.5943, -0.6102, -0.3005, 1.0, -0.1537, -0.1001]
  - [-0.1181, 0.068, 0.0937, -0.1459, -0.2323, 0.2337, 0.9427, -0.1537, 1.0, 0.0539]
  - [0.0423, -0.0204, -0.1541, -0.1815, -0.3129, 0.2953, 0.0877, -0.1001, 0.0539, 1.0]
flagged: [b2, cogs_engine, cogs_transmission]
data:
  files: [/work/main/data/trial1.csv]
  sha256: [01cd79a57be2a40e1b41d8630ddeafaffaed82bad704c2e664efb80c01f9c0f6]
  split: 0.5
  split_time: null
  resample_hz: 100.0
  filter_hz: 6.0
  columns: null
  cog_correction: true
  cog_shift: {engine_speed: 82.8454, transmission_speed: 46.1131, wheel_speed: 100.531}
  speeds_used:
  - [engine_speed, transmission_speed, wheel_speed]
solver: {method: multiple_shooting, discretisation: rk4, substeps: 1, status: Solve_Succeeded, iterations: 20,
  build_s: 0.279, solve_s: 1.869, wall_s: 2.147, uncertainty: gauss_newton, autocorrelation_factor: 13.97}
sensors:
  engine_speed: {estimated_cogs: 83.16, std: 186.67, config_cogs: 120, median_speed_rad_s: 120.64, delay_ms: 0.626,
    std_given_lag: 178.04, config_delay_ms: 0.434, disagrees_with_config: false}
  transmission_speed: {estimated_cogs: 46.02, std: 10.42, config_cogs: 40, median_speed_rad_s: 7.358,
    delay_ms: 18.558, std_given_lag: 3.48, config_delay_ms: 21.349, disagrees_with_config: false}
  wheel_speed: {estimated_cogs: 100.53, std: 3.33, config_cogs: 100, median_speed_rad_s: 2.034, delay_ms: 30.735,
    std_given_lag: 3.32, config_delay_ms: 30.897, disagrees_with_config: false}
software: {drvid: 0.1.0, casadi: 3.8.2}
