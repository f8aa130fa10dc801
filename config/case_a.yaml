# Source Fig. 2 (a): Euler's rigid equations (M ≡ M_rest, Π ≡ 0; d, γ, Σ unused).
# Initial tilt: Λ(0) = (π/2, 0, 0.01) instead of the source's (π/2, 0, 0).
# The source's state puts e₂ exactly on S, an unstable equilibrium: nothing
# happens until round-off grows, so when the first flip comes would depend on
# the integrator and the machine. 0.01 rad makes every run reproducible.
# The exact state: `--exact-initial-state` (CLI) or initial_rotvec:=[1.5707963267948966,0.0,0.0].
/**:
  ros__parameters:
    model: euler
    d: 0.0
    gamma: 0.0
    sigma: 0.1
    rest_moments: [0.0625, 0.25, 1.0]
    angular_momentum: [0.0, 0.0, 4.25]
    initial_rotvec: [1.5707963267948966, 0.0, 0.01]
    t_end: 300.0
    dt_out: 0.05
