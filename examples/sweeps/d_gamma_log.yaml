# The headline map: the (d, γ) plane around case (e) on log axes, 48 × 48, t = 0..1000.
base: {preset: case_e, t_end: 1000}
axes:
  d: {logspace: [-3, 0, 48]}       # exponents: 1e-3 … 1
  gamma: {logspace: [-3, 0, 48]}
chunk: 256
