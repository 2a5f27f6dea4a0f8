# testbed_drivers/driver with Khepera IIIs, each through the Player server it runs (TCP 6665).
/**:
  ros__parameters:
    site: uc
    driver: khepera3
    robot_ids: [11, 12, 13, 14]
    # Player server of each robot, robot_ids order: host or host:port.
    hosts: ['192.168.1.11', '192.168.1.12', '192.168.1.13', '192.168.1.14']
    player_index: 0
    watchdog_timeout_s: 0.5
    heading_timeout_s: 0.5
    rate_hz: 20.0
    status_rate_hz: 1.0
    axle_length_m: 0.0888
    max_wheel_speed_mps: 0.3
    heading_gain: 6.0
    allow_reverse: false
    reconnect_period_s: 0.5
    connect_timeout_s: 1.0
    # On the first connection to each robot, set its odometry to its initial_poses entry
    # (x, y, theta per robot, arena frame, flat) or, without initial_poses, reset it to 0.
    reset_odometry_on_connect: true
    # initial_poses: [0.5, 0.5, 0.0, 1.0, 0.5, 0.0, 1.5, 0.5, 0.0, 2.0, 0.5, 0.0]
    feedback_states: false
    leader_id: -1
