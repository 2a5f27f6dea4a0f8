# Default parameters of swarm_experiments/recorder (one per site, in the site's namespace):
#   recorder --ros-args -r __ns:=/ucla --params-file recorder.yaml -p bag_path:=runs/x/bags/ucla
/**:
  ros__parameters:
    # Relative to the node's namespace (/<site>); absolute names also work.
    topics: [states, remote/states, commands, ground_truth, leader/path, leader/reference,
             controller/status, driver/status, bridge/link_stats, swarm/markers,
             fleet_sim/contacts]
    storage: mcap               # mcap or sqlite3 (read-only)
    discovery_period_s: 0.2     # how often to look for topics not yet recorded, s
