# True parameters of the synthetic bench log bench1.csv (scripts/make_bench_data.py)
schema: drvid.params/1
model: model1
effects: [transmission_sensor_lag, coulomb_friction]
vehicle: bench_two_mass
gear: 1
ratios: {i_t: 1.0, i_f: 1.0}
parameters:
  J1: {value: 0.015, unit: kg m^2, fixed: false}
  J2: {value: 0.016, unit: kg m^2, fixed: false}
  k: {value: 120.0, unit: Nm/rad, fixed: false}
  c: {value: 0.04, unit: Nm s/rad, fixed: false}
  b1: {value: 0.002, unit: Nm s/rad, fixed: false}
  b2: {value: 0.002, unit: Nm s/rad, fixed: false}
  Fc1: {value: 0.05, unit: Nm, fixed: false}
  Fc2: {value: 0.03, unit: Nm, fixed: false}
  alpha: {value: 0.0078, unit: s, fixed: false}
load: {value: 0.0, unit: Nm}
synthetic: {duration: 8.0, rate_hz: 1000.0, seed: 1, current_amplitude: 1.5, filtered_column: motor_speed_filtered,
  speed_noise: 0.01, current_noise: 0.002}
