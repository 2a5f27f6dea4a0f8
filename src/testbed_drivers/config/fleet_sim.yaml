# testbed_drivers/fleet_sim: a virtual testbed standing in for robots and tracker.
/**:
  ros__parameters:
    site: uc
    robot_ids: [11, 12, 13, 14, 15]
    leader_id: 11
    # Every robot's kinematics, limits and body (testbed_drivers/profiles.py): ideal (a
    # unicycle with a 50 mm radius, the default), microcar (car-like, 101.6 x 50.8 mm) or
    # khepera3 (differential drive, 130 mm across). The limits below left at 0 (or absent)
    # are the profile's; a non-zero one overrides it where the kinematics has it.
    robot_profile: ideal
    kinematics: ''              # '': the profile's; or unicycle, bicycle, differential
    rate_hz: 20.0
    seed: 1
    publish_topic_mode: states  # ground_truth: the tracker's synthetic camera renders us
    arena_min: [0.0, 0.0]
    arena_max: [3.0, 3.0]
    robot_radius_m: 0.0         # > 0: round bodies of this radius instead of the profile's
    separate_bodies: true       # push overlapping bodies apart (false: they pass through)
    contacts_rate_hz: 2.0       # fleet_sim/contacts (DiagnosticArray)
    # Empty: random non-overlapping poses in spawn_min..spawn_max (default: the arena).
    # initial_poses: [x0, y0, theta0, x1, y1, theta1, ...]  (m, m, rad)
    min_separation_m: 0.15
    max_turn_rate_rps: 10.0       # unicycle (ideal): turn fast; the model assumes they follow v
    heading_gain: 20.0            # a slow heading loop acts as extra friction on the swarm
    command_latency_s: 0.0
    watchdog_timeout_s: 0.5
    position_noise_m: 0.002
    heading_noise_rad: 0.01
    velocity_noise_mps: 0.005
