#!/usr/bin/env bash
# retargetd with an avatar target (--target AVATAR.vrm): the profile loads
# the avatar's humanoid skeleton through the core's one target loader; a
# stream announcing that skeleton (the retarget tool's avatar BVH, VRM bone
# names) is served onto it; a bad avatar refuses the start (exit 2, the
# file named) and, on SIGHUP, the reload, keeping the old profile.
#   test_avatar_daemon.sh RETARGETD RETARGETCTL RETARGET-SEND RETARGET-SUB RETARGET RDT-TOOL DATA_DIR
set -u
rd=$1 ctl=$2 send=$3 sub=$4 offline=$5 tool=$6 data=$7
take=$data/cmu-mb_13_29-short.bvh
tmp=$(mktemp -d /tmp/rdavatar.XXXXXX)
fails=0
dpid=
spid=

cleanup() {
  [ -n "$spid" ] && kill "$spid" 2>/dev/null
  [ -n "$dpid" ] && kill "$dpid" 2>/dev/null
  wait 2>/dev/null
  rm -rf "$tmp"
}
trap cleanup EXIT

. "$(dirname "$0")/cli_lib.sh"

# a bad avatar refuses the start
head -c 4096 "$data/Godette_vrm_v4.vrm" >"$tmp/cut.vrm"
"$rd" --target "$tmp/cut.vrm" --control "$tmp/c1" --config /dev/null 2>"$tmp/err"; rc=$?
check "[ $rc -eq 2 ] && grep -q 'cut.vrm: .*truncated' $tmp/err" "a truncated avatar: exit 2, the file named"

# the avatar's own skeleton, VRM bone names, metres: what a VR sender sends
"$offline" "$take" --target "$data/Godette_vrm_v4.vrm" -o "$tmp/godette.bvh" -q --budget-ms 0
check "grep -q '^ROOT hips' $tmp/godette.bvh" "the avatar BVH to send"
cp "$data/Godette_vrm_v4.vrm" "$tmp/avatar.vrm"
start_daemon --target "$tmp/avatar.vrm"
check "! grep -qi error $tmp/retargetd.log" "retargetd starts with --target AVATAR.vrm"

serve() { # STREAM: send the avatar take, subscribe, check every frame served
  # 30 Hz: a frame period leaves room on a loaded machine. The subscriber
  # is in before the sender starts, and waits 5 s for a pose (a slow start
  # or a stalled daemon must not end it early)
  local n0
  n0=$(counter subscribers_total)
  "$sub" --from "127.0.0.1:$port" --stream "$1" --jsonl "$tmp/$1.jsonl" --timeout 5 -q &
  spid=$!
  subscribed $((n0 + 1))
  "$send" "$tmp/godette.bvh" --to "127.0.0.1:$port" --stream "$1" --rate 30 -q
  wait "$spid"
  spid=
  show "$1"
}
serve vr
check "served vr 241 $tmp/vr.jsonl" "a stream in the avatar's skeleton is served onto it"

# SIGHUP with the avatar broken: the reload is refused, the profile stays
head -c 4096 "$data/Godette_vrm_v4.vrm" >"$tmp/avatar.vrm"
kill -HUP "$dpid"
# (reading the avatar again takes a while on a loaded machine: 60 s at most)
for _ in $(seq 1200); do grep -q 'configuration unchanged' "$tmp/retargetd.log" && break; sleep 0.05; done
check "grep -q 'reload: .*avatar.vrm: .*truncated.*; configuration unchanged' $tmp/retargetd.log" \
  "SIGHUP with a truncated avatar: refused, the file named"
check "[ $(counter reloads) -eq 0 ]" "no reload counted"
serve vr2
check "served vr2 241 $tmp/vr2.jsonl" "the old profile still serves"
stop_daemon

if [ $fails -gt 0 ]; then
  echo "--- retargetd log"; cat "$tmp/retargetd.log"
  echo "$fails failures"; exit 1
fi
echo "all passed"
