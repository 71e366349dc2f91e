#!/usr/bin/env bash
# Loopback latency benchmark of retargetd: 1, 16 and 64 actors streaming
# 120 Hz, end-to-end latency (send -> subscriber receipt) p50/p99 and
# frames dropped. Not a test (the machine is shared and noisy): a command.
#
#   bench/latency.sh [BUILD_DIR] [SECONDS] [RETARGETD OPTIONS...]
#   e.g. bench/latency.sh build 10 --busy-poll-us 2000
#
# For each row it starts a fresh retargetd (embedded defaults: every stream
# onto the sender's own skeleton, plus the options given) on a free port
# with a temporary control socket, runs retargetd-latency against it and
# stops it.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
build=${1:-$here/../build}
secs=${2:-10}
shift $(( $# < 2 ? $# : 2 ))
extra=("$@")
rd=$build/daemon/retargetd
lat=$build/daemon/retargetd-latency
take=$here/../tests/data/cmu-mb_13_29-short.bvh
for x in "$rd" "$lat"; do
  [ -x "$x" ] || { echo "latency.sh: $x not built (cmake --build $build)" >&2; exit 2; }
done
tmp=$(mktemp -d)
pid=
cleanup() { [ -n "$pid" ] && kill "$pid" 2>/dev/null && wait "$pid" 2>/dev/null; rm -rf "$tmp"; }
trap cleanup EXIT
: > "$tmp/empty.conf"

free_port() {
  python3 -c 'import socket; s=socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}

row() { # ACTORS [--sync]
  local port; port=$(free_port)
  "$rd" --config "$tmp/empty.conf" --listen "127.0.0.1:$port" --control "$tmp/control" \
    --log-level warning "${extra[@]}" 2>> "$tmp/retargetd.log" &
  pid=$!
  for _ in $(seq 50); do [ -S "$tmp/control" ] && break; sleep 0.1; done
  "$lat" --to "127.0.0.1:$port" --bvh "$take" --actors "$1" --rate 120 --seconds "$secs" \
    --warmup 2 --control "$tmp/control" "${@:2}"
  kill "$pid"; wait "$pid" || true; pid=
}

echo "retargetd loopback latency: $(nproc) cores, Linux $(uname -r), $(basename "$take") (31 joints + 7 End Sites),"
echo "rotations+positions to one subscriber, ${secs} s measured after a 2 s warm-up, a fresh daemon per row${extra[*]:+, retargetd ${extra[*]}}"
row 1
row 16
row 64
row 64 --sync # the worst case: all 64 actors' frames at the same instant
if [ -s "$tmp/retargetd.log" ]; then
  echo "retargetd warnings:"; cat "$tmp/retargetd.log"
fi
