# The bridge of one site on transport zenoh, a client of one router (the router command).
/**/bridge:
  ros__parameters:
    site: ucla
    transport: zenoh
    # Site names only: whose states this site receives.
    peers: ['uc']
    zenoh:
      mode: client
      connect: ['tls/router.example.org:7447']
      reliable: true
    tls:
      enabled: true
      ca: ~/swarmnet-certs/ca.pem
      cert: ~/swarmnet-certs/ucla.pem
      key: ~/swarmnet-certs/ucla.key
    heartbeat_period_s: 0.1
    dead_timeout_s: 1.0
    receive_queue_size: 100
    send_queue_size: 100        # matrices waiting for the sender thread; full = drop oldest (counted)
    max_frame_bytes: 1048576
    log_dir: ~/.ros/swarm_bridge
    stats_period_s: 1.0
    cpu_wakeup_latency_us: -1
    realtime_priority: 0
