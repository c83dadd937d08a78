#!/usr/bin/env bash
# Run a command inside a fresh network namespace with only loopback, so DDS discovery and
# python-can's udp_multicast can never reach another host (and parallel runs never meet).
# Falls back to a user namespace when not root; if neither works, runs the command as is with
# EXO_NO_NETNS=1 so that tests needing isolation skip themselves with a clear reason (under
# CI=true those skips are failures: test/required_layers.py).
set -euo pipefail
inner='ip link set lo up && ip link set lo multicast on && ip route add 224.0.0.0/4 dev lo && exec "$@"'
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
if [ "${EXO_IN_NETNS:-}" = 1 ]; then
  exec "$@"
fi
for mode in "-n" "-rn"; do
  if unshare $mode true 2>/dev/null; then
    export EXO_IN_NETNS=1
    exec unshare $mode bash -c "$inner" bash "$@"
  fi
done
echo "in-netns: cannot create a network namespace; running without isolation" >&2
export EXO_NO_NETNS=1
exec "$@"
