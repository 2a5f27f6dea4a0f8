#!/usr/bin/env bash
# Set up, build and run every test of the workspace (unit, node, integration, lint, mypy).
# Exits non-zero if any test fails, errors, or a package produced no test results.
# Extra arguments go to `colcon test` (e.g. --packages-select swarm_control).
set -euo pipefail

root=$(cd "$(dirname "$0")/.." && pwd)
"$root/scripts/setup.sh"
# shellcheck disable=SC1091
. "$root/scripts/env.sh"
cd "$root"

# Tests pick their domains relative to ROS_DOMAIN_ID; never share domain 0 by accident.
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-80}
export ROS_LOG_DIR=${ROS_LOG_DIR:-$root/log/ros}
export PYTHONDONTWRITEBYTECODE=1

# A stale pytest.xml would report an old result: remove them before testing.
find "$root/build" -maxdepth 3 -name 'pytest.xml' -delete 2>/dev/null || true
rm -rf "$root/build/"*/test_results

status=0
# Sequential: the node tests rely on DDS discovery and on timing; two cores are not enough
# to run several packages' graphs at once without starving them.
colcon test --metas "$root/colcon.meta" --executor sequential --return-code-on-test-failure \
  --event-handlers console_direct+ summary+ "$@" || status=$?

summary=$(colcon test-result --verbose --all 2>&1 || true)
echo "$summary"
# colcon writes "1 failure", "2 failures" (and the same for tests and errors).
line=$(echo "$summary" | grep -E '^Summary: [0-9]+ tests?' | tail -1)
read -r tests errors failures skipped < <(echo "$line" \
  | sed -E 's/Summary: ([0-9]+) tests?, ([0-9]+) errors?, ([0-9]+) failures?, ([0-9]+) skipped/\1 \2 \3 \4/')
tests=${tests:-0}; errors=${errors:-0}; failures=${failures:-0}; skipped=${skipped:-0}

# Every package must have produced results.
for pkg in $(colcon list --names-only); do
  if ! find "$root/build/$pkg" -name '*.xml' -path '*test_results*' -o -name 'pytest.xml' \
      -path "*$pkg*" 2>/dev/null | grep -q .; then
    echo "test: package $pkg produced no test results" >&2
    status=1
  fi
done
if [ "$tests" -eq 0 ]; then echo 'test: no test ran' >&2; status=1; fi
if [ "$errors" -ne 0 ] || [ "$failures" -ne 0 ]; then status=1; fi
passed=$((tests - errors - failures - skipped))
echo "swarmnet: $passed passed, $((failures + errors)) failed, $skipped skipped"
exit "$status"
