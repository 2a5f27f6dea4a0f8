# Default parameters of swarm_control/safety_filter (one per site, in its namespace; every
# parameter read-only). Wire it with the controller's and the leader's `commands` remapped to
# `commands_desired` (see the package README).
/**:
  ros__parameters:
    site: ucla
    robot_type: microcar      # microcar (56.8 mm radius), khepera3 (65 mm), virtual
    virtual_radius_m: 0.05    # body radius of robot_type virtual, m
    margin_m: 0.02            # clearance kept between bodies and from the walls, m
    barrier: linear           # linear (gamma h) or cubic (gamma h^3)
    gamma: 5.0                # barrier gain; linear: 1/s, keep gamma / rate_hz <= 1
    max_speed_mps: 0.3
    arena_min: [0.0, 0.0]     # the site's arena, arena frame, m
    arena_max: [3.0, 3.0]
    stale_timeout_s: 0.5      # states older than this stop the robots, s
    command_timeout_s: 0.5    # desired commands older than this are no longer sent, s
    rate_hz: 20.0
    status_rate_hz: 2.0
    control_point_m: 0.0      # > 0: commands move the points this far ahead (the drivers' tracking_point_m)
