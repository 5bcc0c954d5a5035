# Gear-1 Model 1 parameter set of the thesis's truck (Scania 144L530), written by hand
# from the example set that reproduces the numbers printed in chapters 5-6:
# stationary points (5.54)/(6.35), the zero pair of G_um (section 5.4.1), the speed
# gains (5.25), the gear-shift gains (6.50) and the margins (5.32)-(5.33), (6.54)-(6.55).
# i = i_t i_f = 16.41 * 3.6238 = 59.467. The load is that of Examples 5.1 and 6.1.
#   drvid synth speed --gear 1 configs/thesis_example.params.yaml
schema: drvid.params/1
model: model1
effects: []
vehicle: scania_144l530
gear: 1
ratios: {i_t: 16.41, i_f: 3.6238}
parameters:
  J1: {value: 4.0969, unit: kg m^2}     # J_m + J_t/i_t^2 + J_f/i^2 (4.5)
  J2: {value: 7262.8, unit: kg m^2}     # J_w + m r_w^2 (4.5)
  k: {value: 70642.0, unit: Nm/rad}     # drive-shaft stiffness
  c: {value: 7331.9, unit: Nm s/rad}    # drive-shaft damping
  b1: {value: 0.43429, unit: Nm s/rad}  # b_t/i_t^2 + b_f/i^2 (4.5)
  b2: {value: 202.62, unit: Nm s/rad}   # b_w + c_w A_a rho_a r_w^3 + m c_r2 r_w^2 (4.5)
load: {value: 3000.0, unit: Nm}         # Examples 5.1 and 6.1 (about 2 % slope)
