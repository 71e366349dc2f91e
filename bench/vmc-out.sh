#!/usr/bin/env bash
# What VMC out adds to a frame at the daemon: one retargetd onto the shared
# Godette avatar with one subscriber of our protocol and one VMC
# Marionette (a Perl reader that drops what it gets), a take streamed at
# 60 Hz; prints each publisher's publish time per frame (retargetctl counters output.NAME.publish_us_*,
# measured around each publisher's call in the same run, 0.1 us
# resolution) and the stream's solve and receive->publish figures. Not a
# test (the machine is shared): a command.
#
#   bench/vmc-out.sh [BUILD_DIR] [FRAMES]
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
build=${1:-$here/../build}
frames=${2:-600}
rd=$build/daemon/retargetd ctl=$build/daemon/retargetctl
send=$build/clients/retarget-send sub=$build/clients/retarget-sub off=$build/clients/retarget
tool=$build/tests/integration/rdt-tool
avatar=$here/../tests/data/Godette_vrm_v4.vrm

tmp=$(mktemp -d)
pids=()
cleanup() { for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done; wait 2>/dev/null; rm -rf "$tmp"; }
trap cleanup EXIT
"$off" "$here/../tests/data/cmu-mb_13_29-short.bvh" --target "$avatar" -o "$tmp/g.bvh" -q --budget-ms 0
port=$("$tool" port) vport=$("$tool" port)
: >"$tmp/empty.conf"
# the Marionette: reads and drops (oscdump printing 48 lines a frame would
# compete for the two CPUs)
perl -MIO::Socket::INET -e '$s = IO::Socket::INET->new(LocalAddr => "127.0.0.1", LocalPort => shift, Proto => "udp") or die; 1 while $s->recv($d, 65536) || 1' "$vport" & pids+=($!)
"$rd" --config "$tmp/empty.conf" --listen "127.0.0.1:$port" --control "$tmp/ctl" \
  --target "$avatar" --vmc-out "127.0.0.1:$vport" 2>"$tmp/log" & pids+=($!)
for _ in $(seq 100); do [ -S "$tmp/ctl" ] && break; sleep 0.05; done
"$sub" --from "127.0.0.1:$port" --timeout 2 -q & spid=$!
sleep 0.3
"$send" "$tmp/g.bvh" --to "127.0.0.1:$port" --stream g --rate 60 --loop -n "$frames" -q
wait "$spid" || true
"$ctl" --control "$tmp/ctl" counters |
  grep -E '^output\.|^stream\.g\.(frames_out|solve_us_p50|latency_us_p50|latency_us_p99) |^vmc_out_bundles '
