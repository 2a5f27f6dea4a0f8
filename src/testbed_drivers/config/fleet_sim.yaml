# testbed_drivers/fleet_sim: a virtual testbed standing in for robots and tracker.
/**:
  ros__parameters:
    site: uc
    robot_ids: [11, 12, 13, 14, 15]
    leader_id: 11
    kinematics: unicycle        # or bicycle (micro-cars)
    rate_hz: 20.0
    seed: 1
    publish_topic_mode: states  # ground_truth: the tracker's synthetic camera renders us
    arena_min: [0.0, 0.0]
    arena_max: [3.0, 3.0]
    robot_radius_m: 0.05
    # Empty: random non-overlapping poses in spawn_min..spawn_max (default: the arena).
    # initial_poses: [x0, y0, theta0, x1, y1, theta1, ...]  (m, m, rad)
    min_separation_m: 0.15
    max_speed_mps: 0.3
    max_accel_mps2: 1.0
    max_turn_rate_rps: 10.0       # virtual robots turn fast; the model assumes they follow v
    wheelbase_m: 0.1
    max_steering_rad: 0.5
    max_steering_rate_rps: 4.0
    heading_gain: 20.0            # a slow heading loop acts as extra friction on the swarm
    command_latency_s: 0.0
    watchdog_timeout_s: 0.5
    position_noise_m: 0.002
    heading_noise_rad: 0.01
    velocity_noise_mps: 0.005
