# Default parameters of swarm_control/leader (on the leader's site, in its namespace).
/**:
  ros__parameters:
    site: ucla
    leader_id: 0              # the leader robot's id in its site's states (read-only)
    rate_hz: 20.0             # commands and references per second (read-only)
    frame_id: arena
    path_points: 200          # poses in leader/path
    path: circle              # circle, figure_eight, waypoints, hold
    radius_m: 1.0             # circle radius / half-width of the eight
    speed_mps: 0.2            # speed along the path (mean speed for the eight)
    center: [1.5, 1.5]        # circle / eight centre, or the hold point, m
    phase_rad: 0.0            # where on the path the clock starts
    clockwise: false
    waypoints: [0.5, 0.5, 2.5, 0.5, 2.5, 2.5, 0.5, 2.5]
    loop: true
    gain_per_s: 1.0           # P correction toward the reference point
    max_speed_mps: 0.3
    stale_timeout_s: 0.5      # no fresh leader state for this long: command a stop
