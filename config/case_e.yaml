# Source Fig. 2 (e): dissipative Euler equations, d = 0.1, γ = 0.05 (both; the node's default).
# Box a:b:c = 1:2:4, m = 1, units with M3_rest = 1 and spin velocity 1.
# Initial tilt: Λ(0) = (π/2, 0, 0.01) instead of the source's (π/2, 0, 0): see case_a.yaml.
/**:
  ros__parameters:
    model: dissipative
    d: 0.1
    gamma: 0.05
    sigma: 0.1
    rest_moments: [0.0625, 0.25, 1.0]
    angular_momentum: [0.0, 0.0, 4.25]
    initial_rotvec: [1.5707963267948966, 0.0, 0.01]
    t_end: 300.0
    dt_out: 0.05
