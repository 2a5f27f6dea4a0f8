# Default parameters of swarm_experiments/recorder (one per site, in the site's namespace):
#   recorder --ros-args -r __ns:=/ucla --params-file recorder.yaml -p bag_path:=runs/x/bags/ucla
/**:
  ros__parameters:
    # Relative to the node's namespace (/<site>); absolute names also work.
    topics: [states, remote/states, commands, commands_desired, ground_truth, leader/path,
             leader/reference, controller/status, driver/status, safety/status,
             fleet_sim/contacts, bridge/link_stats, swarm/markers]
    storage: mcap               # mcap or sqlite3 (read-only)
    discovery_period_s: 0.2     # how often to look for topics not yet recorded, s
    flush_period_s: 0.5         # a SIGKILL loses at most 1.25 x this, s (read-only)
