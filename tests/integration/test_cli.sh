#!/usr/bin/env bash
# retargetd end to end with the command-line clients, on loopback:
#
#   retarget-send TAKE --rate max -> retargetd -> retarget-sub --record
#
# compared with the offline `retarget` tool on the same input and target
# (--scale '*ForeArm=1.35' on both, then --target --map, then --paper):
# same joints, every frame from the first, FK joint positions within 0.1%
# of the body height (PROTOCOL.md, "Positions only": what a stream of
# positions cannot carry moves no joint). The comparison is of what is
# computed, not of how fast: wall-clock deadlines are taken out of both
# sides (--budget-ms 1000 for the daemon, 0 = none for the tool), or a
# loaded machine would cut a cold solve short on one side only. The daemon
# keeps only the newest of frames that arrive faster than it solves them
# (at --rate max always, at 240 Hz when a loaded machine stalls it), so
# "the same input" is the frames it solved, in order: their sequence
# numbers are in retarget-sub's JSON lines, and the offline tool retargets
# exactly that sequence (the whole take when nothing was dropped).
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
"$ctl" --control "$tmp/none" status 2> "$tmp/err"; rc=$?
check "[ $rc -eq 1 ] && grep -q 'is it running' $tmp/err" "retargetctl without a daemon: exit 1, is it running?"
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
"$tool" bvhcmp "$tmp/max-offline.bvh" "$tmp/max.bvh" 0.001; rc=$?
check "[ $rc -eq 0 ]" "--rate max: recording = offline retarget of the frames solved, every frame (0.1% of body height)"

# ---------------------------------------------- end to end, every frame
ov0=$(counter stream.actor1.drop.overrun) out0=$(counter stream.actor1.frames_out)
"$sub" --from "127.0.0.1:$port" --stream actor1 --record "$tmp/all.bvh" --jsonl "$tmp/all.jsonl" \
  --timeout 1.5 -q &
spid=$!
sleep 0.3
"$send" "$take" --to "127.0.0.1:$port" --stream actor1 --rate 240 -q
wait $spid
show actor1
ov=$(( $(counter stream.actor1.drop.overrun) - ov0 )) out=$(( $(counter stream.actor1.frames_out) - out0 ))
# a stalled daemon keeps the newest frame (a loaded machine): what it
# solved is then a subset of the take, in order
echo "# 240 Hz: daemon solved $out, dropped $ov as overrun"
check "[ $((out + ov)) -eq 241 ] && [ $(lines $tmp/all.jsonl) -eq $out ]" "240 Hz: solved + overrun = 241 frames, every published pose recorded"
"$tool" subset "$take" "$tmp/all.jsonl" "$tmp/all-input.bvh" > /dev/null &&
  "$offline" "$tmp/all-input.bvh" -o "$tmp/offline.bvh" --scale "$scale" --budget-ms 0 -q
"$tool" bvhcmp "$tmp/offline.bvh" "$tmp/all.bvh" 0.001; rc=$?
check "[ $rc -eq 0 ]" "240 Hz: recording = offline retarget of the frames solved, every frame (0.1% of body height)"
check "[ $(counter stream.actor1.sessions) -eq 1 ]" "a second retarget-send is a new session"
"$ctl" --control "$tmp/control" status > "$tmp/status"
check "grep -q 'actor1: profile default' $tmp/status && grep -q 'receive->publish us p50' $tmp/status && grep -q 'drops: late' $tmp/status" "retargetctl status shows the stream"

stop_daemon

# --------------------------------- onto another skeleton: --target, --map
# CMU's MotionBuilder skeleton onto its 3dsMax one (other bone lengths,
# other names, other rest offsets). The daemon sees positions only
# (rt_retarget_pose without source rotations); the offline tool reads the
# rotations, but a cold start (frame 0, the take's T-pose cut at frame 1)
# begins from the source's points on both, so they end at the same
# solution from the first frame. (When the offline tool started from the
# rotation-transfer pose the two were 6.2% of the body height apart at
# frame 1, and it took the temporal term half a second to bring them
# within 1%.)
tgt=$data/cmu-3dsmax_131_01-short.bvh map=$data/cmu-mb-to-3dsmax.map
start_daemon --target "$tgt" --map "$map" --budget-ms 1000
"$sub" --from "127.0.0.1:$port" --record "$tmp/tgt.bvh" --jsonl "$tmp/tgt.jsonl" --timeout 1.5 -q &
spid=$!
sleep 0.3
"$send" "$take" --to "127.0.0.1:$port" --stream mapped --rate 240 -q
wait $spid
show mapped
"$tool" subset "$take" "$tmp/tgt.jsonl" "$tmp/tgt-input.bvh" > /dev/null &&
  "$offline" "$tmp/tgt-input.bvh" -o "$tmp/tgt-offline.bvh" --target "$tgt" --map "$map" --budget-ms 0 -q
"$tool" bvhcmp "$tmp/tgt-offline.bvh" "$tmp/tgt.bvh" 0.001; rc=$?
check "[ $rc -eq 0 ]" "--target --map: recording = offline retarget of the frames solved, every frame (0.1% of body height)"
check "[ $(grep -c 'End Site' $tmp/tgt.bvh) -eq $(grep -c 'End Site' $tgt) ]" "--target: the target's End Sites are in the recording"
stop_daemon

# ------------------------------------------ the paper's solver: --paper
# the same take through a daemon run with --paper, against the offline
# tool's --paper: the flag reaches every stream's retargeter. The paper's
# solver stops after 50 iterations unconverged, and where it stops depends
# on the last bits of its input (the wire's single precision), the more so
# the farther apart the frames it solves are (a loaded machine drops more):
# measured 0.35-0.48% of the body height with fewer than 10 of 241 frames
# dropped, 2.1% with 125 dropped (load average 12). Checked every frame
# within 5%, and against the fast solver's output, which it is not.
start_daemon --scale "$scale" --budget-ms 1000 --paper
"$ctl" --control "$tmp/control" status > "$tmp/status"
check "grep -q 'solver paper' $tmp/status" "--paper: retargetctl status says solver paper"
"$sub" --from "127.0.0.1:$port" --record "$tmp/paper.bvh" --jsonl "$tmp/paper.jsonl" --timeout 1.5 -q &
spid=$!
sleep 0.3
"$send" "$take" --to "127.0.0.1:$port" --stream paper --rate 240 -q
wait $spid
show paper
"$tool" subset "$take" "$tmp/paper.jsonl" "$tmp/paper-input.bvh" > /dev/null
"$offline" "$tmp/paper-input.bvh" -o "$tmp/paper-offline.bvh" --scale "$scale" --budget-ms 0 --paper -q
"$offline" "$tmp/paper-input.bvh" -o "$tmp/fast-offline.bvh" --scale "$scale" --budget-ms 0 -q
"$tool" bvhcmp "$tmp/paper-offline.bvh" "$tmp/paper.bvh" 0.05; rc=$?
check "[ $rc -eq 0 ]" "--paper: recording = offline retarget --paper of the frames solved, every frame (5% of body height)"
"$tool" bvhcmp "$tmp/fast-offline.bvh" "$tmp/paper.bvh" 0.0001 > /dev/null; rc=$?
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
kill -HUP "$dpid"
# (the reload happens on the daemon's next wakeup: polled, 60 s at most)
for _ in $(seq 1200); do [ "$(counter reloads)" -ge 1 ] && break; sleep 0.05; done
check "[ $(counter reloads) -eq 1 ]" "SIGHUP re-reads the config"
# retargetctl reload (the unit's ExecReload=): the daemon's verdict
"$ctl" --control "$tmp/control" reload > "$tmp/out" 2>&1; rc=$?
check "[ $rc -eq 0 ] && grep -q '^ok: configuration reloaded' $tmp/out && [ $(counter reloads) -eq 2 ]" \
  "retargetctl reload: exit 0, ok"
printf '[daemon]\nbudget_ms = banana\n' > "$tmp/empty.conf"
"$ctl" --control "$tmp/control" reload > "$tmp/out" 2> "$tmp/err"; rc=$?
check "[ $rc -eq 3 ] && grep -q 'empty.conf:2: \[daemon\] budget_ms' $tmp/err && [ ! -s $tmp/out ] && [ $(counter reloads) -eq 2 ]" \
  "retargetctl reload of a bad config: exit 3, the file and line on stderr, the old config kept"
"$ctl" --control "$tmp/control" status | grep -q '^budget 5.00 ms'
check "[ $? -eq 0 ]" "after the refused reload: the old budget still in effect"
: > "$tmp/empty.conf"
"$ctl" --control "$tmp/control" reload > /dev/null; rc=$?
check "[ $rc -eq 0 ] && [ $(counter reloads) -eq 3 ]" "retargetctl reload after the fix: exit 0"
# someone the socket does not let in: a message naming it and the group
if [ "$(id -u)" -eq 0 ] && command -v setpriv > /dev/null; then
  setpriv --reuid 65534 --regid 65534 --clear-groups "$ctl" --control "$tmp/control" status 2> "$tmp/err"; rc=$?
  check "[ $rc -eq 1 ] && grep -q '$tmp/control: permission denied' $tmp/err && grep -q \"group 'retargetd'\" $tmp/err" \
    "retargetctl as a user who may not connect: exit 1, permission denied, names group retargetd"
fi
stop_daemon

if [ $fails -gt 0 ]; then
  echo "--- retargetd log"; cat "$tmp/retargetd.log"
  echo "$fails failures"; exit 1
fi
echo "all passed"
