#!/usr/bin/env bash
# retargetd end to end with the command-line clients, on loopback:
#
#   retarget-send TAKE --rate max -> retargetd -> retarget-sub --record
#
# compared with the offline `retarget` tool on the same input and target
# (--scale '*ForeArm=1.35' on both): same joints, every frame, FK joint
# positions within 1% of the body height. The comparison is of what is
# computed, not of how fast: wall-clock deadlines are taken out of both
# sides (--budget-ms 1000 for the daemon, 0 = none for the tool), or a
# loaded machine would cut a cold solve short on one side only. At --rate max the daemon keeps
# only the newest of frames that arrive faster than it solves them, so "the
# same input" is the frames it solved (their sequence numbers are in
# retarget-sub's JSON lines); a second run at 240 Hz gets every frame
# through and is compared with the offline output of the whole take.
# Then the faults, each with a clean stream or subscriber that must keep
# being served and counters that must say what happened: a proxy dropping,
# duplicating and reordering 10% of a sender's datagrams, a sender
# restarted mid-take, a subscriber killed without unsubscribing, a flood
# of garbage from another socket, a subscriber that never echoes its
# cookie. And the daemon's own command line: --help, --version, bad
# options and configs, SIGHUP, SIGTERM.
#
# usage: test_cli.sh RETARGETD RETARGETCTL RETARGET-SEND RETARGET-SUB RETARGET RDT-TOOL DATA_DIR
set -u
rd=$1 ctl=$2 send=$3 sub=$4 offline=$5 tool=$6 data=$7
take=$data/cmu-mb_13_29-short.bvh
scale='*ForeArm=1.35'
tmp=$(mktemp -d /tmp/rdcli.XXXXXX)
fails=0
dpid=
bg=()

cleanup() {
  for p in "${bg[@]}"; do kill "$p" 2>/dev/null; done
  [ -n "$dpid" ] && kill "$dpid" 2>/dev/null
  wait 2>/dev/null
  rm -rf "$tmp"
}
trap cleanup EXIT

. "$(dirname "$0")/cli_lib.sh"

# ------------------------------------------------------ the command line
"$rd" --help > "$tmp/help" 2>&1; rc=$?
check "[ $rc -eq 0 ] && grep -q -- --target $tmp/help && grep -q -- --config $tmp/help" "retargetd --help"
check "\"$rd\" --version | grep -q '^retargetd [0-9]'" "retargetd --version"
"$rd" --frobnicate 2> "$tmp/err"; rc=$?
check "[ $rc -eq 2 ] && grep -q frobnicate $tmp/err" "unknown option: exit 2"
"$rd" --config "$tmp/nonexistent.conf" --control "$tmp/c1" 2> "$tmp/err"; rc=$?
check "[ $rc -eq 2 ] && grep -q nonexistent $tmp/err" "a missing --config file: exit 2"
printf '[daemon]\nbudget_ms = 5\nlisten_on = 1\n' > "$tmp/bad.conf"
"$rd" --config "$tmp/bad.conf" --control "$tmp/c1" 2> "$tmp/err"; rc=$?
check "[ $rc -eq 2 ] && grep -q 'bad.conf:3:.*listen_on' $tmp/err" "an unknown config key: exit 2, file:line"
printf '[stream x]\nprofile = nope\n' > "$tmp/bad.conf"
"$rd" --config "$tmp/bad.conf" --control "$tmp/c1" 2> "$tmp/err"; rc=$?
check "[ $rc -eq 2 ] && grep -q nope $tmp/err" "a stream with an undefined profile: exit 2"
# a list continued over indented lines is joined; a path is not a list
printf '[profile default]\ntarget = %s\n  %s\n' "$data/cmu-3dsmax_131_01-short.bvh" "$tmp/second.bvh" > "$tmp/bad.conf"
"$rd" --config "$tmp/bad.conf" --control "$tmp/c1" 2> "$tmp/err"; rc=$?
check "[ $rc -eq 2 ] && grep -q 'bad.conf:2: \[profile default\] target: continued' $tmp/err" "a target continued on an indented line: exit 2, file:line"
"$rd" --map x.map --control "$tmp/c1" 2> "$tmp/err"; rc=$?
check "[ $rc -eq 2 ]" "--map without --target: exit 2"
"$rd" --target "$tmp/none.bvh" --control "$tmp/c1" --config /dev/null 2> "$tmp/err"; rc=$?
check "[ $rc -eq 2 ] && grep -q none.bvh $tmp/err" "a missing --target: exit 2"
"$ctl" --help | grep -q status; check "[ $? -eq 0 ]" "retargetctl --help"
"$ctl" --control "$tmp/none" status 2> /dev/null; rc=$?
check "[ $rc -eq 1 ]" "retargetctl without a daemon: exit 1"
example=$data/../../systemd/retargetd.conf.example
# the example as shipped, and with its self-contained examples enabled
sed -e 's/^#\(\[profile default\]\)/\1/' -e 's/^#\(scale = \*ForeArm\)/\1/' \
    -e 's/^#\(\[profile longarms\]\)/\1/' -e 's/^#\(scale = Left\)/\1/' \
    -e 's/^#\(\[stream actor2\]\)/\1/' -e 's/^#\(profile = longarms\)/\1/' \
    "$example" > "$tmp/example-on.conf"
for conf in "$example" "$tmp/example-on.conf"; do
  p=$("$tool" port)
  "$rd" --config "$conf" --listen "127.0.0.1:$p" --control "$tmp/c3" 2> "$tmp/example.log" &
  d3=$!
  for _ in $(seq 100); do [ -S "$tmp/c3" ] && break; sleep 0.05; done
  check "[ -S $tmp/c3 ]" "retargetd runs with $(basename "$conf")"
  kill -TERM $d3; wait $d3
done
check "grep -q 'profiles longarms; 1 stream rules' $tmp/example.log" "the example's profiles and streams are read"
if [ ! -e /etc/retargetd/retargetd.conf ]; then
  p=$("$tool" port)
  "$rd" --listen "127.0.0.1:$p" --control "$tmp/c2" 2> "$tmp/defaults.log" &
  d2=$!
  for _ in $(seq 100); do [ -S "$tmp/c2" ] && break; sleep 0.05; done
  check "\"$ctl\" --control $tmp/c2 status | grep -q 'streams: 0'" "no config file: runs on embedded defaults"
  kill -TERM $d2; wait $d2
fi

# ------------------------------------------------ end to end, --rate max
start_daemon --scale "$scale" --budget-ms 1000
"$sub" --from "127.0.0.1:$port" --record "$tmp/max.bvh" --jsonl "$tmp/max.jsonl" --timeout 1.5 -q &
spid=$!
sleep 0.3
"$send" "$take" --to "127.0.0.1:$port" --stream actor1 --rate max -q
wait $spid; rc=$?
check "[ $rc -eq 0 ] && [ -s $tmp/max.bvh ]" "retarget-sub recorded the --rate max stream"
out=$(counter stream.actor1.frames_out) over=$(counter stream.actor1.drop.overrun)
echo "# --rate max: daemon solved ${out:-?}, dropped ${over:-?} as overrun (it keeps the newest)"
check "[ $((${out:-0} + ${over:-0})) -eq 241 ]" "--rate max: solved + overrun = 241 frames"
check "[ $(lines $tmp/max.jsonl) -eq ${out:-x} ]" "--rate max: every published pose recorded"
"$tool" subset "$take" "$tmp/max.jsonl" "$tmp/max-input.bvh" > /dev/null &&
  "$offline" "$tmp/max-input.bvh" -o "$tmp/max-offline.bvh" --scale "$scale" --budget-ms 0 -q
"$tool" bvhcmp "$tmp/max-offline.bvh" "$tmp/max.bvh" 0.01; rc=$?
check "[ $rc -eq 0 ]" "--rate max: recording = offline retarget of the frames solved (1% of body height)"

# ---------------------------------------------- end to end, every frame
ov0=$(counter stream.actor1.drop.overrun)
"$sub" --from "127.0.0.1:$port" --stream actor1 --record "$tmp/all.bvh" --jsonl "$tmp/all.jsonl" \
  --timeout 1.5 -q &
spid=$!
sleep 0.3
"$send" "$take" --to "127.0.0.1:$port" --stream actor1 --rate 240 -q
wait $spid
show actor1
ov=$(( $(counter stream.actor1.drop.overrun) - ov0 ))
if [ $ov -eq 0 ]; then
  "$offline" "$take" -o "$tmp/offline.bvh" --scale "$scale" --budget-ms 0 -q
  "$tool" bvhcmp "$tmp/offline.bvh" "$tmp/all.bvh" 0.01; rc=$?
  check "[ $rc -eq 0 ]" "240 Hz: every frame, recording = offline retarget of the take (1% of body height)"
else
  # the machine stalled the daemon for more than a frame period: it kept
  # the newest; compare with what it solved, as at --rate max
  echo "# 240 Hz: $ov frames overrun (a loaded machine); comparing with the frames solved"
  check "[ $ov -le 24 ]" "240 Hz: at most 10% overrun"
  "$tool" subset "$take" "$tmp/all.jsonl" "$tmp/all-input.bvh" > /dev/null &&
    "$offline" "$tmp/all-input.bvh" -o "$tmp/offline.bvh" --scale "$scale" --budget-ms 0 -q
  "$tool" bvhcmp "$tmp/offline.bvh" "$tmp/all.bvh" 0.01; rc=$?
  check "[ $rc -eq 0 ]" "240 Hz: recording = offline retarget of the frames solved (1% of body height)"
fi
check "[ $(counter stream.actor1.sessions) -eq 1 ]" "a second retarget-send is a new session"
"$ctl" --control "$tmp/control" status > "$tmp/status"
check "grep -q 'actor1: profile default' $tmp/status && grep -q 'receive->publish us p50' $tmp/status && grep -q 'drops: late' $tmp/status" "retargetctl status shows the stream"

stop_daemon

# --------------------------------- onto another skeleton: --target, --map
# CMU's MotionBuilder skeleton onto its 3dsMax one (other bone lengths,
# other names). The daemon sees positions only (rt_retarget_pose without
# source rotations), so a cold start begins from the source's own pose
# rather than the offline tool's rotation transfer; at the take's T-pose
# cut (frame 1) it lands a few percent away and the temporal term brings
# it back within 1% in about half a second (measured: 6.3% at frame 1,
# 0.95% at frame 59, 0.01% by frame 180). Checked: within 1% from frame 60.
tgt=$data/cmu-3dsmax_131_01-short.bvh map=$data/cmu-mb-to-3dsmax.map
start_daemon --target "$tgt" --map "$map" --budget-ms 1000
"$sub" --from "127.0.0.1:$port" --record "$tmp/tgt.bvh" --jsonl "$tmp/tgt.jsonl" --timeout 1.5 -q &
spid=$!
sleep 0.3
"$send" "$take" --to "127.0.0.1:$port" --stream mapped --rate 240 -q
wait $spid
show mapped
if [ "$(counter stream.mapped.drop.overrun)" -eq 0 ]; then
  "$offline" "$take" -o "$tmp/tgt-offline.bvh" --target "$tgt" --map "$map" --budget-ms 0 -q
else
  "$tool" subset "$take" "$tmp/tgt.jsonl" "$tmp/tgt-input.bvh" > /dev/null &&
    "$offline" "$tmp/tgt-input.bvh" -o "$tmp/tgt-offline.bvh" --target "$tgt" --map "$map" --budget-ms 0 -q
fi
"$tool" bvhcmp "$tmp/tgt-offline.bvh" "$tmp/tgt.bvh" 0.01 60; rc=$?
check "[ $rc -eq 0 ]" "--target --map: recording = offline retarget from frame 60 on (1% of body height)"
check "[ $(grep -c 'End Site' $tmp/tgt.bvh) -eq $(grep -c 'End Site' $tgt) ]" "--target: the target's End Sites are in the recording"
stop_daemon

# ------------------------------------------ the paper's solver: --paper
# the same take through a daemon run with --paper, against the offline
# tool's --paper: the flag reaches every stream's retargeter
start_daemon --scale "$scale" --budget-ms 1000 --paper
"$ctl" --control "$tmp/control" status > "$tmp/status"
check "grep -q 'solver paper' $tmp/status" "--paper: retargetctl status says solver paper"
"$sub" --from "127.0.0.1:$port" --record "$tmp/paper.bvh" --jsonl "$tmp/paper.jsonl" --timeout 1.5 -q &
spid=$!
sleep 0.3
"$send" "$take" --to "127.0.0.1:$port" --stream paper --rate 240 -q
wait $spid
show paper
if [ "$(counter stream.paper.drop.overrun)" -eq 0 ]; then
  cp "$take" "$tmp/paper-input.bvh"
else
  "$tool" subset "$take" "$tmp/paper.jsonl" "$tmp/paper-input.bvh" > /dev/null
fi
"$offline" "$tmp/paper-input.bvh" -o "$tmp/paper-offline.bvh" --scale "$scale" --budget-ms 0 --paper -q
"$offline" "$tmp/paper-input.bvh" -o "$tmp/fast-offline.bvh" --scale "$scale" --budget-ms 0 -q
"$tool" bvhcmp "$tmp/paper-offline.bvh" "$tmp/paper.bvh" 0.01 60; rc=$?
check "[ $rc -eq 0 ]" "--paper: recording = offline retarget --paper from frame 60 on (1% of body height)"
"$tool" bvhcmp "$tmp/fast-offline.bvh" "$tmp/paper.bvh" 0.0001 60 > /dev/null; rc=$?
check "[ $rc -ne 0 ]" "--paper: the recording is not the fast solver's"
stop_daemon
"$rd" --solver slow --control "$tmp/c1" 2> "$tmp/err"; rc=$?
check "[ $rc -eq 2 ] && grep -q \"'slow' is not fast or paper\" $tmp/err" "--solver slow: exit 2, named"
start_daemon

# ------------------------------------------------ 10% lost, dup, reordered
pport=$("$tool" port)
"$tool" proxy "$pport" "$port" 10 10 10 4 > "$tmp/proxy.out" & bg+=($!)
"$sub" --from "127.0.0.1:$port" --stream clean --jsonl "$tmp/clean.jsonl" --timeout 1.5 -q &
spid=$!
sleep 0.3
"$send" "$take" --to "127.0.0.1:$pport" --stream lossy --rate 120 -q & lpid=$!
"$send" "$take" --to "127.0.0.1:$port" --stream clean --rate 120 -q
wait $lpid; wait $spid
cat "$tmp/proxy.out"
echo "# lossy: in $(counter stream.lossy.frames_in), late $(counter stream.lossy.drop.late), duplicate $(counter stream.lossy.drop.duplicate), lost $(counter stream.lossy.lost)"
check "[ $(counter stream.lossy.drop.late) -gt 0 ] && [ $(counter stream.lossy.drop.duplicate) -gt 0 ] && [ $(counter stream.lossy.lost) -gt 0 ]" "lossy sender: late, duplicate and lost frames counted"
check "[ $(counter stream.lossy.frames_out) -gt 150 ]" "lossy sender: still retargeted"
show clean; echo "# clean: $(lines $tmp/clean.jsonl) poses recorded"
check "served clean 241 $tmp/clean.jsonl" "lossy: the clean stream beside it is served"

# ---------------------------------------------- a sender restarted mid-take
"$sub" --from "127.0.0.1:$port" --stream restarted --jsonl "$tmp/restart.jsonl" --timeout 1.5 -q &
spid=$!
sleep 0.3
"$send" "$take" --to "127.0.0.1:$port" --stream restarted --rate 240 --count 120 -q
"$send" "$take" --to "127.0.0.1:$port" --stream restarted --rate 240 -q
wait $spid
show restarted
sessions=$(grep -o '"session":"*[0-9a-fx]*' "$tmp/restart.jsonl" | sort -u | wc -l)
check "[ $(counter stream.restarted.sessions) -eq 1 ] && [ $sessions -eq 2 ]" "restarted sender: a new session, counted; the subscriber sees both"
check "served restarted 361 $tmp/restart.jsonl" "restarted sender: 120 + 241 frames in, every pose out"

# ------------------------------------------------- a subscriber vanishes
"$sub" --from "127.0.0.1:$port" --stream steady --jsonl "$tmp/steady.jsonl" --timeout 2 -q &
spid=$!
"$sub" --from "127.0.0.1:$port" --stream steady -q --timeout 10 & vpid=$!
sleep 0.3
exp0=$(counter subscribers_expired)
"$send" "$take" --to "127.0.0.1:$port" --stream steady --rate 120 --loop --count 600 -q &
s2=$!
sleep 1; kill -KILL $vpid; wait $vpid 2>/dev/null
wait $s2; wait $spid
show steady
check "[ $(( $(counter subscribers_expired) - exp0 )) -eq 1 ]" "a killed subscriber expires"
check "served steady 600 $tmp/steady.jsonl" "the other subscriber got every pose"

# ------------------------------------------------------------- flood
"$tool" flood "$port" 2.5 > "$tmp/flood.out" & bg+=($!)
"$sub" --from "127.0.0.1:$port" --stream calm --jsonl "$tmp/calm.jsonl" --timeout 1.5 -q &
spid=$!
sleep 0.3
"$send" "$take" --to "127.0.0.1:$port" --stream calm --rate 120 -q
wait $spid
sleep 0.5
cat "$tmp/flood.out"
echo "# flood counters: $("$ctl" --control "$tmp/control" counters | grep '^bad\.' | tr '\n' ' ')"
check "[ $(counter bad.malformed) -gt 0 ] && [ $(counter bad.size) -gt 0 ] && [ $(counter bad.version) -gt 0 ] && [ $(counter bad.nonfinite) -gt 0 ] && [ $(counter bad.unannounced) -gt 0 ]" "flood: garbage counted by reason"
show calm
check "served calm 241 $tmp/calm.jsonl" "flood: the stream beside it is served"

# --------------------------------------------------------- no cookie echo
"$tool" nocookie "$port" 5; rc=$?
check "[ $rc -eq 0 ]" "a subscriber that never echoes gets one small Cookie per Subscribe, nothing else"

# ------------------------------------------------------------- signals
kill -HUP "$dpid"; sleep 0.3
check "[ $(counter reloads) -eq 1 ]" "SIGHUP re-reads the config"
stop_daemon

if [ $fails -gt 0 ]; then
  echo "--- retargetd log"; cat "$tmp/retargetd.log"
  echo "$fails failures"; exit 1
fi
echo "all passed"
