# Default parameters of swarm_viz/live_view for the paper's experiment 2 on one machine:
# UCLA on ROS_DOMAIN_ID 51, UC on 52 (scripts/site.sh's presets), both served on one port.
# install/swarm_viz/lib/swarm_viz/live_view --ros-args --params-file live_view.yaml
/**:
  ros__parameters:
    sites: [ucla, uc]
    domains: [51, 52]         # one per site, in the order of sites; [] = this node's domain
    host: 127.0.0.1           # 0.0.0.0 serves every interface (Foxglove on another machine)
    port: 8765
    arena_min: [0.0, 0.0]     # m, arena frame; one pair for all sites or one per site
    arena_max: [3.0, 3.0]
    frame_id: arena
    body_shape: box           # box or cylinder
    body_size: [0.06, 0.06, 0.03]   # length, width, height, m
    scene_rate_hz: 20.0
    stale_timeout_s: 1.0
    show_remote: true
    niceness: 10              # the control path's nodes (niceness 0) get the CPU first
