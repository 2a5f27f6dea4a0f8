# The paper's experiment 2: two sites of ten robots each and a leader circling, run offline with
#   simulate experiment2.yaml --out DIR
# Arena units (m, s); the model runs in model units through the scales below (the controller's
# defaults), one step per 20 Hz control period, as the controller steps it.
duration_s: 60.0
rate_hz: 20.0
integrator: rk4
seed: 2
length_scale_m: 0.05   # m per model length unit
time_scale_s: 0.25     # s per model time unit
gains: {}              # MorseParams overrides (model units); empty = the paper's constants
cutoff: null           # Morse cutoff, model units; null = all pairs
leader:
  site: ucla
  path: circle
  center: [1.5, 1.5]
  radius_m: 1.0
  speed_mps: 0.2
  phase_rad: 0.0
sites:
  - {name: ucla, robots: 10}
  - {name: uc, robots: 10}
start:
  region: [0.5, 0.5, 2.5, 2.5]   # xmin, ymin, xmax, ymax, m
  min_separation_m: 0.15
  speed_mps: 0.0
snapshots_s: [0.0, 5.0, 10.0, 20.0, 40.0, 60.0]
