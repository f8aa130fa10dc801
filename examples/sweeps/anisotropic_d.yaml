# Tail relaxation rate over per-axis diffusion d2, d3 (a random design), for the linear theory.
base: {preset: case_e, t_end: 600, gamma: 0.1}
samples: {n: 200, seed: 7, design: lhs, ranges: {d2: [0.02, 0.5], d3: [0.02, 0.5], sigma: [0.02, 0.2]}}
