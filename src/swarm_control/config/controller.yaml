# Default parameters of swarm_control/controller (one per site; run it in the site's namespace,
# e.g. --ros-args -r __ns:=/ucla -p site:=ucla --params-file controller.yaml).
# Model gains are in model units (the paper's constants); scales map them to the arena.
/**:
  ros__parameters:
    site: ucla
    rate_hz: 20.0             # model steps and command messages per second (read-only)
    markers_rate_hz: 5.0      # swarm/markers per second (read-only)
    stale_timeout_s: 0.5      # local states older than this are left out
    remote_stale_timeout_s: 2.0  # remote states (they carry the link's delay) older than this
    extrapolate_states: true  # predict states to now
    remote_prediction: model  # model (the swarm from the remote stamp), model_remote, linear
    length_scale_m: 0.05      # arena metres per model length unit
    time_scale_s: 0.25        # seconds per model time unit
    C0: 0.01                  # velocity alignment
    Cl: 0.005                 # leader attraction
    Cr: 9.0                   # Morse repulsion strength
    Ca: 5.0                   # Morse attraction strength
    lr: 2.0                   # Morse repulsion length
    la: 12.0                  # Morse attraction length
    alpha: 0.0                # self-propulsion
    beta: 0.2                 # nonlinear friction
    integrator: rk4           # rk4 or semi_implicit
    cutoff: 0.0               # Morse cutoff, model units; 0 = all pairs
    max_speed_mps: 0.3
    max_turn_rate_rps: 3.0
    arena_min: [0.0, 0.0]     # m, arena frame
    arena_max: [3.0, 3.0]
    arena_margin_m: 0.1
    max_robots: 100           # most robots in one incoming matrix
    input_margin_m: 1.0       # incoming positions may lie this far outside the arena, m
    max_input_speed_mps: 2.0  # largest plausible measured speed, m/s
    clock_tolerance_s: 0.5    # incoming stamps may be this far ahead of the clock, s
