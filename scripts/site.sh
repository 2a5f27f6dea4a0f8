#!/usr/bin/env bash
# Bring up one swarmnet site: one process per node (`ros2 run` on a full ROS 2 install, else
# install/<pkg>/lib/<pkg>/<exe>), all in the namespace /<site>, parameters from each package's
# config YAML (share/<pkg>/config) plus the site's own values below. Ctrl-C stops every node
# (SIGINT, then SIGTERM, then SIGKILL).
#
#   scripts/site.sh SITE [options]
#
# SITE presets: ucla (client, followers 1-10, leader 0, domain 51) and uc (server, followers
# 101-110, no leader, domain 52). Any other name needs --robots.
#
# Options:
#   --domain N          ROS_DOMAIN_ID of this site
#   --role ROLE         bridge role: server, client, or none (no bridge)
#   --listen HOST:PORT  where a server listens (default 127.0.0.1:47470)
#   --peers LIST        bridge peers, comma-separated: NAME@HOST:PORT to dial (client), NAME
#                       to accept (server) (defaults: ucla uc@127.0.0.1:47470, uc ucla)
#   --robots IDS        follower ids: 1-10 or 1,2,3
#   --leader ID|none    this site's leader robot id (it follows the leader path)
#   --testbed KIND      virtual (fleet_sim, default), tracked (fleet_sim's true poses seen by
#                       the tracker through its synthetic camera), microcar (the real micro-car driver
#                       against fake micro-cars on a serial pty) or khepera3 (the real Khepera
#                       III driver against fake Player servers on 127.0.0.1)
#   --seed N            fleet simulator seed (start poses; presets: ucla 1, uc 2)
#   --run-dir DIR       logs/, bags/<site>, links/ and certs/ go here (default runs/site-<site>)
#   --certs DIR         TLS certificates (default <run-dir>/certs, made by make_certs if absent)
#   --no-record         no rosbag2 recorder
#   --print             print the plan instead of running it: one line per step,
#                       "once|node<TAB>name<TAB>command" (the experiment runner reads it)
set -euo pipefail

root=$(cd "$(dirname "$0")/.." && pwd)
# shellcheck disable=SC1091
[ -n "${SWARMNET_ROOT:-}" ] || . "$root/scripts/env.sh"

usage() { sed -n '2,30p' "$0" | sed 's/^# \{0,1\}//'; }
[ $# -ge 1 ] || { usage >&2; exit 2; }
case "$1" in -h|--help) usage; exit 0 ;; esac
site=$1; shift
case "$site" in
  ucla) domain=51; role=client; robots=1-10; leader=0; peers=uc@127.0.0.1:47470; seed=1 ;;
  uc) domain=52; role=server; robots=101-110; leader=none; peers=ucla; seed=2 ;;
  *) domain=''; role=none; robots=''; leader=none; peers=''; seed='' ;;
esac
[[ "$site" =~ ^[a-z][a-z0-9_]*$ ]] || { echo "site.sh: bad site name '$site'" >&2; exit 2; }
listen=127.0.0.1:47470
testbed=virtual
run_dir=''
certs=''
record=1
print=0
while [ $# -gt 0 ]; do
  need() { [ $# -ge 2 ] || { echo "site.sh: $1 needs a value" >&2; exit 2; }; }
  case "$1" in
    --domain) need "$@"; domain=$2; shift 2 ;;
    --role) need "$@"; role=$2; shift 2 ;;
    --listen) need "$@"; listen=$2; shift 2 ;;
    --peers) need "$@"; peers=$2; shift 2 ;;
    --robots) need "$@"; robots=$2; shift 2 ;;
    --leader) need "$@"; leader=$2; shift 2 ;;
    --testbed) need "$@"; testbed=$2; shift 2 ;;
    --seed) need "$@"; seed=$2; shift 2 ;;
    --run-dir) need "$@"; run_dir=$2; shift 2 ;;
    --certs) need "$@"; certs=$2; shift 2 ;;
    --no-record) record=0; shift ;;
    --print) print=1; shift ;;
    -h|--help) usage; exit 0 ;;
    *) echo "site.sh: unknown option '$1' (try --help)" >&2; exit 2 ;;
  esac
done

[[ "$domain" =~ ^[0-9]+$ ]] && [ "$domain" -le 232 ] \
  || { echo "site.sh: --domain must be 0..232 (got '$domain')" >&2; exit 2; }
case "$role" in server|client|none) ;; *)
  echo "site.sh: --role must be server, client or none (got '$role')" >&2; exit 2 ;; esac
case "$testbed" in virtual|tracked|microcar|khepera3) ;; *)
  echo "site.sh: --testbed must be virtual, tracked, microcar or khepera3 (got '$testbed')" >&2; exit 2 ;;
esac
[ -n "$robots" ] || { echo "site.sh: --robots is required for site '$site'" >&2; exit 2; }
[ "$leader" = none ] || [[ "$leader" =~ ^[0-9]+$ ]] \
  || { echo "site.sh: --leader must be an id or none (got '$leader')" >&2; exit 2; }

# Robot ids as a YAML list: 1-10 -> [1, 2, ..., 10]; 1,5,7 -> [1, 5, 7].
id_list() {
  local spec=$1 out='' part a b i
  IFS=',' read -ra parts <<< "$spec"
  for part in "${parts[@]}"; do
    if [[ "$part" =~ ^([0-9]+)-([0-9]+)$ ]]; then
      a=${BASH_REMATCH[1]}; b=${BASH_REMATCH[2]}
      for ((i = a; i <= b; i++)); do out+="${out:+, }$i"; done
    elif [[ "$part" =~ ^[0-9]+$ ]]; then
      out+="${out:+, }$part"
    else
      echo "site.sh: bad robot ids '$spec'" >&2; exit 2
    fi
  done
  echo "[$out]"
}
followers=$(id_list "$robots")
if [ "$leader" = none ]; then
  fleet=$followers; leader_param=-1
else
  fleet="[$leader, ${followers#[}"; leader_param=$leader
fi

run_dir=${run_dir:-$root/runs/site-$site}
run_dir=$(mkdir -p "$run_dir" && cd "$run_dir" && pwd)
certs=${certs:-$run_dir/certs}
mkdir -p "$run_dir/logs/ros" "$run_dir/links" "$run_dir/bags"

# The prefix a package is installed in (install/<pkg> here, /opt/ros/jazzy or a workspace).
prefix_of() {
  local dir
  IFS=':' read -ra dirs <<< "${AMENT_PREFIX_PATH:-}"
  for dir in "${dirs[@]}"; do
    [ -f "$dir/share/$1/package.xml" ] && { echo "$dir"; return 0; }
  done
  echo "site.sh: package $1 is not installed (run scripts/setup.sh)" >&2
  exit 1
}
# The command that runs an executable of a package.
exe() {
  local prefix
  if command -v ros2 >/dev/null 2>&1; then
    printf '%s ' ros2 run "$1" "$2"
  else
    prefix=$(prefix_of "$1") || return 1
    printf '%s ' "$prefix/lib/$1/$2"
  fi
}
# The default parameter file of a node, if its package installs one.
params_of() {
  local prefix
  prefix=$(prefix_of "$1") || return 1
  [ -f "$prefix/share/$1/config/$2.yaml" ] \
    && printf -- '--params-file %s ' "$prefix/share/$1/config/$2.yaml"
  return 0
}
steps=()
# node NAME PKG EXE CONFIG name:=value ...: a ROS node in /<site> with its config YAML.
node() {
  local name=$1 pkg=$2 executable=$3 config=$4; shift 4
  local line p command params
  command=$(exe "$pkg" "$executable") || exit 1
  params=$(params_of "$pkg" "$config") || exit 1
  line="env ROS_DOMAIN_ID=$domain ROS_LOG_DIR=$run_dir/logs/ros $command"
  line+="--ros-args -r __ns:=/$site $params"
  for p in "$@"; do line+="-p $(printf '%q' "$p") "; done
  steps+=("node"$'\t'"$site/$name"$'\t'"${line% }")
}
# plain KIND NAME PKG EXE ARGS...: a program that is not a ROS node (fake hardware, certs).
plain() {
  local kind=$1 name=$2 pkg=$3 executable=$4; shift 4
  local line p
  line=$(exe "$pkg" "$executable") || exit 1
  for p in "$@"; do line+="$(printf '%q' "$p") "; done
  steps+=("$kind"$'\t'"$site/$name"$'\t'"${line% }")
}

# The recorder first: it is up when the others announce their topics.
if [ "$record" = 1 ]; then
  node recorder swarm_experiments recorder recorder "bag_path:=$run_dir/bags/$site"
fi
# Start poses of real-driver testbeds: a grid 0.35 m apart round the arena centre, along +x
# (micro-cars and Kheperas on grids offset by half a step, so two such sites never overlap).
# start_poses IDS ORIGIN: the grid's first corner at (ORIGIN, ORIGIN) m.
start_poses() {
  echo "$1" | tr ',' '\n' | awk -v o="$2" '{k = NR - 1; printf "%s%.3f,%.3f,0",
    (NR > 1 ? ";" : ""), o + 0.35 * (k % 4), o + 0.35 * int(k / 4)}'
}
# The arena every node of a site agrees on (the leader's circle: centre 1.5, 1.5, radius 1).
arena=(arena_min:='[0.0, 0.0]' arena_max:='[3.0, 3.0]')
case "$testbed" in
  virtual)
    node fleet_sim testbed_drivers fleet_sim fleet_sim "site:=$site" "robot_ids:=$fleet" \
      "leader_id:=$leader_param" "${arena[@]}" ${seed:+"seed:=$seed"} ;;
  microcar)
    # The real micro-car driver code path: radio frames over a pty to fake micro-cars, whose
    # telemetry the driver publishes as the site's states (no tracker here).
    radio=$run_dir/logs/$site-radio
    ids=${fleet#[}; ids=${ids%]}; ids=${ids// /}
    poses=$(start_poses "$ids" 0.9)
    plain node fake_microcar testbed_drivers fake_microcar --robots "$ids" --link "$radio" \
      --poses "$poses"
    node driver testbed_drivers driver driver_microcar "site:=$site" 'driver:=microcar' \
      "robot_ids:=$fleet" "port:=$radio" 'feedback_states:=true' 'gps_relay:=false' \
      "leader_id:=$leader_param" ;;
  tracked)
    # The real tracker code path: fleet_sim's true poses rendered by the tracker's synthetic
    # overhead camera (AprilTags on a 3 x 3 m floor), detected, calibrated and filtered.
    arena_file=$run_dir/logs/$site-arena.yaml
    {
      echo '# Written by scripts/site.sh --testbed tracked: the 3 x 3 m arena, 0.1 m robot tags.'
      echo 'arena: {size_m: [3.0, 3.0], dictionary: apriltag_36h11}'
      echo 'reference_tags:'
      for corner in '500, x: 0.1, y: 0.1' '501, x: 2.9, y: 0.1' '502, x: 2.9, y: 2.9' \
                    '503, x: 0.1, y: 2.9'; do
        echo "  - {id: $corner, theta: 0.0, size_m: 0.15}"
      done
      echo 'robot_defaults: {tag_size_m: 0.1, heading_offset_rad: 0.0, tag_offset_m: [0.0, 0.0]}'
      echo 'robots:'
      ids=${fleet#[}; ids=${ids%]}
      for id in ${ids//,/ }; do echo "  - {id: $id}"; done
      echo 'track_unlisted_tags: false'
    } > "$arena_file"
    node fleet_sim testbed_drivers fleet_sim fleet_sim "site:=$site" "robot_ids:=$fleet" \
      "leader_id:=$leader_param" "${arena[@]}" ${seed:+"seed:=$seed"} \
      'publish_topic_mode:=ground_truth' 'robot_radius_m:=0.08' 'min_separation_m:=0.25'
    node tracker overhead_tracker tracker tracker "site:=$site" "leader_id:=$leader_param" \
      "arena_file:=$arena_file" 'cameras:=[top]' 'camera.top.source:=synthetic' \
      'camera.top.fps:=15.0' 'camera.top.width:=900' 'camera.top.height:=900' ;;
  khepera3)
    # The real Khepera III driver code path: Player (TCP) to one fake Player server per robot
    # on 127.0.0.1, ports from a base set by the domain so two sites never share one.
    base_port=$((20000 + 32 * domain))
    ids=${fleet#[}; ids=${ids%]}; ids=${ids// /}
    poses=$(start_poses "$ids" 1.075)
    hosts=$(echo "$ids" | tr ',' '\n' | awk -v base="$base_port" \
      '{printf "%s\047127.0.0.1:%d\047", (NR > 1 ? ", " : ""), base + NR - 1}')
    # Each robot's odometry is set on connecting to where it was placed (all floats: rclpy
    # refuses a list mixing 0 and 0.0).
    initial=$(echo "$poses" | tr ';' '\n' | awk -F, '{printf "%s%.3f, %.3f, %.3f",
      (NR > 1 ? ", " : ""), $1, $2, $3}')
    plain node fake_player testbed_drivers fake_player --robots "$ids" --base-port "$base_port" \
      --poses "$poses"
    node driver testbed_drivers driver driver_khepera3 "site:=$site" 'driver:=khepera3' \
      "robot_ids:=$fleet" "hosts:=[$hosts]" "initial_poses:=[$initial]" \
      'feedback_states:=true' "leader_id:=$leader_param" ;;
esac
node controller swarm_control controller controller "site:=$site" "${arena[@]}"
if [ "$leader" != none ]; then
  node leader swarm_control leader leader "site:=$site" "leader_id:=$leader"
fi
if [ "$role" != none ]; then
  if [ ! -f "$certs/ca.pem" ]; then
    # One CA for this site and its peers; sites on other hosts need these same files.
    cert_sites=$(printf '%s\n' ucla uc "$site" $(echo "${peers//,/ }" | sed 's/@[^ ]*//g') \
      | awk 'NF && !seen[$0]++' | tr '\n' ' ')
    # shellcheck disable=SC2086
    plain once make_certs swarm_bridge make_certs --out "$certs" $cert_sites
  fi
  # Peers quoted: rcl's YAML reader refuses a bare name@host:port inside [...].
  quoted=$(echo "$peers" | sed "s/[^,]*/'&'/g")
  bridge=("site:=$site" "role:=$role" "log_dir:=$run_dir/links" "tls.ca:=$certs/ca.pem"
          "tls.cert:=$certs/$site.pem" "tls.key:=$certs/$site.key" "peers:=[$quoted]")
  if [ "$role" = server ]; then
    bridge+=("listen_host:=${listen%:*}" "listen_port:=${listen##*:}")
  fi
  # The role's defaults (heartbeats, queues, backoff) from bridge_<role>.yaml; the site's own
  # values given here override them.
  node bridge swarm_bridge bridge "bridge_$role" "${bridge[@]}"
fi

if [ "$print" = 1 ]; then
  printf '%s\n' "${steps[@]}"
  exit 0
fi

# Run the steps in order (one-shot ones to completion), every node in its own process group
# (job control), so a Ctrl-C here is forwarded once to each node and nothing is left behind.
set -m
pids=()
names=()
stopping=0
stop_all() {
  [ "$stopping" = 1 ] && return
  stopping=1
  echo "site.sh: stopping $site" >&2
  local sig pid wait_s deadline alive
  for sig in INT TERM KILL; do
    alive=0
    for pid in "${pids[@]}"; do
      kill -0 "$pid" 2>/dev/null && { kill -s "$sig" -- "-$pid" 2>/dev/null || true; alive=1; }
    done
    [ "$alive" = 1 ] || break
    case $sig in INT) wait_s=8 ;; TERM) wait_s=3 ;; *) wait_s=2 ;; esac
    deadline=$((SECONDS + wait_s))
    while [ $SECONDS -lt $deadline ]; do
      alive=0
      for pid in "${pids[@]}"; do kill -0 "$pid" 2>/dev/null && alive=1; done
      [ "$alive" = 1 ] || break
      sleep 0.2
    done
  done
}
trap 'stop_all; exit 130' INT TERM
trap 'stop_all' EXIT
for entry in "${steps[@]}"; do
  IFS=$'\t' read -r kind name command <<< "$entry"
  log="$run_dir/logs/${name//\//_}.log"
  if [ "$kind" = once ]; then
    echo "site.sh: $name" >&2
    eval "$command" > "$log" 2>&1 || { echo "site.sh: $name failed (see $log)" >&2; exit 1; }
  else
    eval "$command" > "$log" 2>&1 < /dev/null &
    pids+=($!); names+=("$name")
    echo "site.sh: started $name (pid $!, log $log)" >&2
    if [ "${name#*/}" = recorder ]; then
      # The others start once the bag is open, so it holds their first messages.
      for _ in $(seq 200); do
        grep -q 'bag open:' "$log" 2>/dev/null || ! kill -0 "${pids[-1]}" 2>/dev/null && break
        sleep 0.1
      done
    fi
  fi
done
echo "site.sh: site $site up on ROS_DOMAIN_ID=$domain; Ctrl-C stops it" >&2
# Report each node that exits; keep serving with the others until all are gone or Ctrl-C.
while :; do
  alive=0
  for i in "${!pids[@]}"; do
    pid=${pids[$i]}
    [ -z "$pid" ] && continue
    if kill -0 "$pid" 2>/dev/null; then alive=1; else
      wait "$pid" && rc=0 || rc=$?
      echo "site.sh: ${names[$i]} exited with $rc (see $run_dir/logs/${names[$i]//\//_}.log)" >&2
      pids[i]=''
    fi
  done
  [ "$alive" = 1 ] || break
  wait -n 2>/dev/null || true
done
