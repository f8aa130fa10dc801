# Relaxation time against the initial tilt from the intermediate axis (grows like ln(1/tilt)).
base: {preset: case_e, t_end: 400}
axes:
  tilt: {logspace: [-8, -1, 15]}
