#!/usr/bin/env bash
# Run one of the paper's experiments on this machine and leave a run folder with the bags,
# delay logs, figures and summary.json:
#
#   scripts/experiment.sh [1|2|3|netem|sweep] [--duration SECONDS] [--out DIR] [...]
#
# Default: experiment 2 (two sites, UCLA and UC, on separate ROS domains, joined only by the
# bridge over TLS on loopback), 60 s, into runs/<UTC time>-exp2. `--help` lists every option.
# `--sites ucla,uc,eth` (experiment 2): three or more virtual sites, each on its own ROS domain,
# through one Zenoh router the runner starts; every site receives every other site's states.
# netem and sweep need root (network namespaces). Remake a run's figures with
#   install/swarm_experiments/lib/swarm_experiments/analyze RUN_DIR   (or ros2 run ... analyze)
# Runs `ros2 run swarm_experiments experiment` where a ros2 CLI is on PATH, else the installed
# <prefix>/lib/swarm_experiments/experiment; relative paths are from the repository root.
set -euo pipefail

root=$(cd "$(dirname "$0")/.." && pwd)
# shellcheck disable=SC1091
. "$root/scripts/env.sh"
cd "$root"
if command -v ros2 >/dev/null 2>&1; then
  exec ros2 run swarm_experiments experiment "$@"
fi
IFS=':' read -ra prefixes <<< "${AMENT_PREFIX_PATH:-}"
for prefix in "${prefixes[@]}"; do
  if [ -f "$prefix/share/swarm_experiments/package.xml" ]; then
    exec "$prefix/lib/swarm_experiments/experiment" "$@"
  fi
done
echo "experiment.sh: swarm_experiments is not built: run scripts/setup.sh" >&2
exit 1
