# Which arrangement should I build?  BSA against SEA over the spring stiffness.
# Run:  testbed explore examples/stiffness_study.yaml
name: stiffness
params: calibrated
configs:
  BSA: ../configs/bsa.tb
  SEA: ../configs/sea.tb
parameters:
  S.K: "5:30:5"          # N*m/rad
experiments:
  - tf: [0.5, 1.0]
sequences:
  BSA: [[BRK, SEA], [STG, SEA]]
  SEA: [[SEA]]
