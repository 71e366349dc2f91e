#!/bin/sh
# The Python example client end to end: retargetd on a free loopback port,
# retarget-send replaying a bundled CMU take, retarget_sub.py printing poses.
#   selftest.sh RETARGETD RETARGET_SEND PB2_DIR BVH
# Exit 77 (skipped) without Debian's python3-protobuf.
set -eu
retargetd=$1 send=$2 pb2=$3 bvh=$4
here=$(cd "$(dirname "$0")" && pwd)
py=/usr/bin/python3
[ -x "$py" ] || py=python3
"$py" -c 'import google.protobuf' 2>/dev/null || { echo "skipped: no python3-protobuf"; exit 77; }
[ -f "$pb2/retarget_pb2.py" ] || { echo "skipped: $pb2/retarget_pb2.py not generated (protoc)"; exit 77; }
tmp=$(mktemp -d)
dpid=
cleanup() { [ -n "$dpid" ] && kill "$dpid" 2>/dev/null; rm -rf "$tmp"; }
trap cleanup EXIT
port=$("$py" -c 'import socket; s=socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
"$retargetd" --listen "127.0.0.1:$port" --control "$tmp/control" >"$tmp/daemon.log" 2>&1 &
dpid=$!
sleep 0.3
RETARGET_PB2_DIR=$pb2 "$py" "$here/retarget_sub.py" --from "127.0.0.1:$port" --count 20 --timeout 10 >"$tmp/py.out" 2>&1 &
ppid=$!
sleep 0.5
"$send" "$bvh" --to "127.0.0.1:$port" --stream selftest --count 120 -q
rc=0
wait "$ppid" || rc=$?
cat "$tmp/py.out"
[ "$rc" -eq 0 ] || { echo "retarget_sub.py exited $rc"; cat "$tmp/daemon.log"; exit 1; }
grep -q '^subscribed' "$tmp/py.out"
grep -q '^target selftest: 31 joints' "$tmp/py.out"
[ "$(grep -c '^selftest #' "$tmp/py.out")" -eq 20 ]
echo "ok"
