# The source's claim over the (d, γ) plane around case (e), t = 0..3000 (ten times longer).
base: {preset: case_e, t_end: 3000}
axes:
  d: [0.0, 0.05, 0.1, 0.2, 0.4]
  gamma: [0.0, 0.01, 0.05, 0.1, 0.5]
chunk: 5
