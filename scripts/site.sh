#!/usr/bin/env bash
# Bring up one swarmnet site: one process per node, all in the namespace /<site>, parameters
# from each package's config YAML plus the site's own values; Ctrl-C stops every node (SIGINT,
# then SIGTERM, then SIGKILL). The steps come from swarm_experiments' plan (plan.py), the same
# the experiment runner starts; `scripts/site.sh --help` lists the options.
#
#   scripts/site.sh SITE [options]          e.g. scripts/site.sh uc --run-dir runs/manual
#   scripts/site.sh SITE [options] --print  the plan: one "once|node<TAB>name<TAB>command" line
#                                           per step
#
# Through a Zenoh router: --transport zenoh --router tls/HOST:PORT --peers OTHER,SITES (one
# site also --start-router).
#
# SITE presets: ucla (client, followers 1-10, leader 0, domain 51) and uc (server, followers
# 101-110, no leader, domain 52); any other name needs --domain and --robots.
# Runs `ros2 run swarm_experiments site` where a ros2 CLI is on PATH, else the installed
# <prefix>/lib/swarm_experiments/site (which, likewise, starts every node through `ros2 run`
# or the installed executables).
set -euo pipefail

root=$(cd "$(dirname "$0")/.." && pwd)
# shellcheck disable=SC1091
[ -n "${SWARMNET_ROOT:-}" ] || . "$root/scripts/env.sh"

if command -v ros2 >/dev/null 2>&1; then
  exec ros2 run swarm_experiments site "$@"
fi
IFS=':' read -ra prefixes <<< "${AMENT_PREFIX_PATH:-}"
for prefix in "${prefixes[@]}"; do
  if [ -f "$prefix/share/swarm_experiments/package.xml" ]; then
    exec "$prefix/lib/swarm_experiments/site" "$@"
  fi
done
echo "site.sh: package swarm_experiments is not installed (run scripts/setup.sh)" >&2
exit 1
