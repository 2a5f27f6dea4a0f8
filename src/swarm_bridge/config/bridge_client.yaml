# The bridge of the site that dials (the paper: UCLA).
/**/bridge:
  ros__parameters:
    site: ucla
    role: client
    # name@host:port of each site to dial; the server's certificate must name that site.
    peers: ['uc@uc-bridge.example.org:9540']
    tls:
      enabled: true
      ca: ~/swarmnet-certs/ca.pem
      cert: ~/swarmnet-certs/ucla.pem
      key: ~/swarmnet-certs/ucla.key
    send_rate_hz: 0.0
    heartbeat_period_s: 0.1
    # Floors, first contact and ceilings of the timeouts that follow the round trip.
    dead_timeout_s: 1.0
    dead_timeout_max_s: 10.0
    connect_timeout_s: 0.5
    connect_timeout_initial_s: 2.0
    connect_timeout_max_s: 4.0
    handshake_timeout_s: 2.0
    handshake_timeout_max_s: 10.0
    # Used only when listening (role server).
    pre_handshake_timeout_s: 0.5
    max_pending_connections: 64
    max_pending_per_source: 8
    backoff_initial_s: 0.05
    backoff_max_s: 0.5
    send_queue_size: 100
    receive_queue_size: 100
    max_frame_bytes: 1048576
    # true: matrices as sealed UDP datagrams (the latest-value mode), if the peer has them too.
    datagrams: false
    max_datagram_bytes: 1200
    log_dir: ~/.ros/swarm_bridge
    stats_period_s: 1.0
    # -1 leaves the host's CPU idle states alone; 0 holds a PM QoS request that keeps idle
    # CPUs polling while the bridge runs (needs root; costs power; lowers the latency, see
    # bench/RESULTS.md).
    cpu_wakeup_latency_us: -1
    # 0 = normal scheduling; 1-99 = every bridge thread under SCHED_FIFO at this priority
    # (needs CAP_SYS_NICE or an rtprio limit). See the README.
    realtime_priority: 0
