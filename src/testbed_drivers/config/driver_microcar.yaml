# testbed_drivers/driver with the UCLA micro-car radio. Run in the site namespace:
#   driver --ros-args -r __ns:=/ucla --params-file share/testbed_drivers/config/driver_microcar.yaml
/**:
  ros__parameters:
    site: ucla
    driver: microcar
    robot_ids: [1, 2, 3, 4]
    # serial_for_url: /dev/ttyUSB0, socket://host:port (ser2net, fake_microcar --transport tcp),
    # rfc2217://host:port, or the pty fake_microcar prints.
    port: /dev/ttyUSB0
    baudrate: 115200
    watchdog_timeout_s: 0.5
    heading_timeout_s: 0.5
    rate_hz: 20.0
    status_rate_hz: 1.0
    wheelbase_m: 0.075          # the microcar profile (testbed_drivers/profiles.py)
    max_speed_mps: 0.3
    max_steering_rad: 0.5
    heading_gain: 6.0
    allow_reverse: false
    reconnect_period_s: 0.5
    connect_timeout_s: 1.0
    gps_relay: true
    # A car is "connected" only while its last telemetry frame is this fresh, s.
    telemetry_timeout_s: 1.0
    feedback_states: false
    leader_id: -1
