# Source Fig. 2 (b): dissipative Euler equations, d = 0, γ = 0 (reversible; the soft M₁ reaches 0).
# Box a:b:c = 1:2:4, m = 1, units with M3_rest = 1 and spin velocity 1.
# Initial tilt: Λ(0) = (π/2, 0, 0.01) instead of the source's (π/2, 0, 0): see case_a.yaml.
/**:
  ros__parameters:
    model: dissipative
    d: 0.0
    gamma: 0.0
    sigma: 0.1
    rest_moments: [0.0625, 0.25, 1.0]
    angular_momentum: [0.0, 0.0, 4.25]
    initial_rotvec: [1.5707963267948966, 0.0, 0.01]
    t_end: 300.0
    dt_out: 0.05
