# 200 independent thermal paths of case (e) at each of three temperatures (issue 14's replicas):
#   quasirigid-sim sweep examples/sweeps/thermal_replicas.yaml --out replicas.zarr
#   quasirigid-sim sweep-plot replicas.zarr --distribution relaxation_time --out relaxation.png
base: {preset: case_e, t_end: 300, sde_dt: 0.1}   # sde_dt 0.1: 1 % in the presets' means (README)
axes:
  temperature: [0.001, 0.005, 0.02]
replicas: 200
chunk: 200
