# The gear-1 thesis example set (thesis_example.params.yaml) with two effects a
# diagnosis could find on the truck: a 0.1 s first-order sensor lag (3.6) and a
# drive-shaft backlash of half width 0.03 rad (2.53). Written by hand, as the plant
# to check a controller designed on the nominal set against:
#   drvid synth speed configs/thesis_example.params.yaml \
#       --verify-on configs/thesis_example_lag_backlash.params.yaml
schema: drvid.params/1
model: model1
effects: [transmission_sensor_lag, drive_shaft_backlash]
vehicle: scania_144l530
gear: 1
ratios: {i_t: 16.41, i_f: 3.6238}
parameters:
  J1: {value: 4.0969, unit: kg m^2}
  J2: {value: 7262.8, unit: kg m^2}
  k: {value: 70642.0, unit: Nm/rad}
  c: {value: 7331.9, unit: Nm s/rad}
  b1: {value: 0.43429, unit: Nm s/rad}
  b2: {value: 202.62, unit: Nm s/rad}
  alpha: {value: 0.1, unit: s}          # sensor filter time constant (3.6)
  alpha_b: {value: 0.03, unit: rad}     # backlash half width (2.53)
load: {value: 3000.0, unit: Nm}
