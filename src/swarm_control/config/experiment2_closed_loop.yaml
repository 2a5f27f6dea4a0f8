# The paper's experiment 2 run through the live system's code, offline:
#   simulate experiment2_closed_loop.yaml --out DIR
# one controller per site (control.follower_commands with the controller's default limits),
# ideal robots that move at their last command, the leader steered along its path by the
# leader node's law, and every site-to-site link delayed by the paper's measured 0.124 s.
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
closed_loop:
  delay_s: 0.124          # one-way link delay, s (the paper measured 0.124 s and 0.1154 s)
  extrapolate: true       # controllers predict delayed states to now
  prediction: model       # how: model (the controller's default), model_remote or linear (x + v age)
  stale_timeout_s: 0.5
  remote_stale_timeout_s: 2.0
  loss: 0.0               # fraction of the matrices each link loses
  loss_mode: drop         # drop (latest value) or retransmit (a TCP stream: late, holds the rest)
  max_speed_mps: 0.3      # controller limits, as config/controller.yaml
  max_turn_rate_rps: 3.0
  arena_min: [0.0, 0.0]
  arena_max: [3.0, 3.0]
  arena_margin_m: 0.1
  leader_gain_per_s: 1.0  # as config/leader.yaml
  leader_max_speed_mps: 0.3
  robot: ideal            # ideal (moves at its command) or unicycle (as fleet_sim's robots)
  robot_heading_gain: 3.0       # unicycle: yaw rate per rad of heading error, 1/s
  robot_max_turn_rate_rps: 3.0  # unicycle: yaw-rate limit
  robot_max_accel_mps2: 1.0     # unicycle: acceleration limit
