#!/usr/bin/env bash
# Distance streams end to end with the command-line clients, on loopback:
#
#   retarget-send TAKE --distances default [--noise-mm 5 --dropout 0.1]
#                 [--anchors default] -> retargetd -> retarget-sub
#
# beside the same take sent as positions, onto the same target (forearms
# 35% longer). Checked:
#
# - the suit's streams are served (every frame in; out + overrun = in;
#   nothing else dropped), their input kind and anchors are in the
#   counters, and their recordings have the target skeleton of the
#   position stream (same HIERARCHY);
# - the daemon adds nothing to the core: its poses are those `rdt-tool
#   suitref` computes in-process from the same simulated measurements (the
#   same seed), on the rig the daemon builds, solving the frames the daemon
#   solved: mean joint error <= 5 mm from the third frame on (frames 0 and
#   1 of the CMU take are its T-pose and the jump out of it, a cut whose
#   cold solve is sensitive to everything), after a rigid fit without
#   anchors, as they are with anchors (placed in the room). Measured: the
#   same to the printed precision (0.00 mm). What may differ on a loaded
#   machine: a daemon more than a frame late may take in a part of the
#   next frame before it solves one. A unit error (CMU vs cm: x5.6), a
#   node id off by one or
#   anchors in the wrong axes give tens of centimetres; the same with the
#   UWB-like noise model (--noise-model uwb, with and without anchors:
#   measured 0.00 mm too, the hold counted in frames of the announced
#   frame time);
# - the poses from distances are those from positions up to the distance
#   solve's error: mean joint error <= 5 cm (aligned, and with anchors in
#   the room). This is a bound on gross errors only (a wrong joint map, a
#   mirrored body); the solver's accuracy is the core's own tests' (the
#   issue's goals: 2 cm aligned, 3 cm with anchors, on ../shared/mocap);
# - parts lost: through a proxy dropping, duplicating and reordering 10% of
#   the datagrams, the suit's frames still become poses (frames solved
#   with parts missing counted), and a clean stream beside it is served;
# - retarget-send's suit options: --help, and bad values refused (exit 2).
#
# usage: test_dist_cli.sh RETARGETD RETARGETCTL RETARGET-SEND RETARGET-SUB RDT-TOOL DATA_DIR
set -u
rd=$1 ctl=$2 send=$3 sub=$4 tool=$5 data=$6
take=$data/cmu-mb_13_29-short.bvh
scale='*ForeArm=1.35'
cmu=0.056444444444444444 # metres per CMU unit (0.0254 / 0.45, rtc_units_metres)
tmp=$(mktemp -d /tmp/rddist.XXXXXX)
fails=0
dpid=
bg=()

cleanup() { # KEEP=1 in the environment keeps the recordings
  for p in "${bg[@]}"; do kill "$p" 2>/dev/null; done
  [ -n "$dpid" ] && kill "$dpid" 2>/dev/null
  wait 2>/dev/null
  [ -n "${KEEP:-}" ] && echo "kept $tmp" || rm -rf "$tmp"
}
trap cleanup EXIT

. "$(dirname "$0")/cli_lib.sh"
hierarchy() { sed '/^MOTION/,$d' "$1"; }

# ------------------------------------------------- retarget-send's options
"$send" --help > "$tmp/help"
check "grep -q -- --distances $tmp/help && grep -q -- --noise-mm $tmp/help && grep -q -- --noise-model $tmp/help && grep -q -- --anchors $tmp/help && grep -q -- --seed $tmp/help" "retarget-send --help: the suit options"
for args in "--noise-mm 5" "--distances default --noise-mm -1" "--distances default --dropout 1.5" \
            "--distances Hips,NoSuchJoint" "--distances default --anchors 1,2" \
            "--distances @$tmp/none.txt" "--seed 3" "--distances default --noise-model laser" \
            "--distances default --noise-model uwb --noise-mm 5" "--noise-model uwb"; do
  # shellcheck disable=SC2086
  "$send" "$take" --to 127.0.0.1:9 $args -q 2> "$tmp/err"; rc=$?
  check "[ $rc -eq 2 ] && [ -s $tmp/err ]" "retarget-send $args: refused, exit 2 ($(head -c 100 "$tmp/err" | head -1))"
done

# --------------------------------- suits and positions, one after the other
# (one stream at a time: a sanitized build on a shared machine keeps up).
# The counters of all three are read after the last: on a loaded machine
# that can be more than the default stream_timeout_ms (10 s) after the
# first stream's last frame, which would retire it with its counters, so
# the daemons here keep a silent stream for a day (retirement is
# test_faults_wire's). The hold (hold_ms, 100 ms) counts frames by their
# sequence numbers, in the daemon as in suitref, so a stalled daemon holds
# a pair exactly as the core does.
daemon_conf=$(printf '[daemon]\nstream_timeout_ms = 86400000\n')
start_daemon --scale "$scale" --budget-ms 1000
# (each subscriber is in before its sender starts, and waits 5 s for a pose:
# a sender that starts slowly or a daemon stalled for a second must not end
# it early)
take_as() { # STREAM RETARGET-SEND-OPTIONS...
  local s=$1 p n0
  shift
  n0=$(counter subscribers_total)
  "$sub" --from "127.0.0.1:$port" --stream "$s" --record "$tmp/$s.bvh" --jsonl "$tmp/$s.jsonl" \
    --timeout 5 -q &
  p=$!
  subscribed $((n0 + 1))
  "$send" "$take" --to "127.0.0.1:$port" --stream "$s" --rate 120 -q "$@"
  wait $p
}
take_as pos
take_as suit --distances default --noise-mm 5 --dropout 0.1 --seed 1
take_as suitA --distances default --noise-mm 5 --dropout 0.1 --anchors default --seed 2
for s in pos suit suitA; do show $s; done
for s in pos suit suitA; do
  check "served $s 241 $tmp/$s.jsonl" "$s: every frame in, every pose out and recorded"
done
check "[ \"$(counter stream.suit.input)\" = distances ] && [ \"$(counter stream.suitA.input)\" = distances ] && [ \"$(counter stream.pos.input)\" = positions ]" "input kinds in the counters"
check "[ $(counter stream.suitA.anchors) -eq 4 ] && [ $(counter stream.suitA.anchored) -eq 1 ] && [ $(counter stream.suit.anchored) -eq 0 ]" "suitA: 4 anchors, placed in the room; suit: body frame"
check "[ $(counter stream.suit.dist_pairs) -gt 0 ] && [ $(counter stream.suit.dist_partial) -eq 0 ]" "suit: pairs taken in, no frame short of a part"
"$ctl" --control "$tmp/control" status > "$tmp/status"
check "grep -q 'input distances, 4 anchors' $tmp/status && grep -q 'input positions' $tmp/status" "retargetctl status shows the input kind"
check "[ -s $tmp/suit.bvh ] && diff <(hierarchy $tmp/pos.bvh) <(hierarchy $tmp/suit.bvh) > /dev/null && diff <(hierarchy $tmp/pos.bvh) <(hierarchy $tmp/suitA.bvh) > /dev/null" "the suits' recordings have the position stream's target skeleton"
stop_daemon
# the UWB model (a daemon of their own: the streams above retire while
# these play)
start_daemon --scale "$scale" --budget-ms 1000
take_as suitU --distances default --noise-model uwb --dropout 0.1 --seed 3
take_as suitUA --distances default --noise-model uwb --dropout 0.1 --anchors default --seed 4
for s in suitU suitUA; do show $s; check "served $s 241 $tmp/$s.jsonl" "$s: every frame in, every pose out and recorded"; done
stop_daemon

# the daemon against the core in-process, on the frames it solved
"$tool" suitref "$take" $cmu "$scale" 5 0.1 none 1 "$tmp/suit-ref.jsonl" "$tmp/suit.jsonl" &&
  "$tool" posecmp "$tmp/suit-ref.jsonl" "$tmp/suit.jsonl" $cmu aligned 0.005 2; rc=$?
check "[ $rc -eq 0 ]" "suit: the daemon's poses are the core's on the same measurements (aligned, 5 mm)"
"$tool" suitref "$take" $cmu "$scale" 5 0.1 default 2 "$tmp/suitA-ref.jsonl" "$tmp/suitA.jsonl" &&
  "$tool" posecmp "$tmp/suitA-ref.jsonl" "$tmp/suitA.jsonl" $cmu room 0.005 2; rc=$?
check "[ $rc -eq 0 ]" "suitA: the daemon's poses are the core's on the same measurements (in the room, 5 mm)"
"$tool" suitref "$take" $cmu "$scale" uwb 0.1 none 3 "$tmp/suitU-ref.jsonl" "$tmp/suitU.jsonl" &&
  "$tool" posecmp "$tmp/suitU-ref.jsonl" "$tmp/suitU.jsonl" $cmu aligned 0.005 2; rc=$?
check "[ $rc -eq 0 ]" "suitU: the daemon's poses are the core's on the same UWB-model measurements (aligned, 5 mm)"
"$tool" suitref "$take" $cmu "$scale" uwb 0.1 default 4 "$tmp/suitUA-ref.jsonl" "$tmp/suitUA.jsonl" &&
  "$tool" posecmp "$tmp/suitUA-ref.jsonl" "$tmp/suitUA.jsonl" $cmu room 0.005 2; rc=$?
check "[ $rc -eq 0 ]" "suitUA: the daemon's poses are the core's on the same UWB-model measurements (in the room, 5 mm)"
# against positions (a bound on gross errors), on every frame both streams
# solved: each drops its own frames as overrun when the machine stalls it
# (counted by served above), so the frames in both are not 90% of either on
# a loaded machine (measured: 202 of pos's 229, suit 211, load average 15);
# at least half the take (120 frames) is compared
"$tool" posecmp "$tmp/pos.jsonl" "$tmp/suit.jsonl" $cmu aligned 0.05 2 120; rc=$?
check "[ $rc -eq 0 ]" "suit: the poses are the position stream's up to the solve's error (aligned, 5 cm)"
"$tool" posecmp "$tmp/pos.jsonl" "$tmp/suitA.jsonl" $cmu room 0.05 2 120; rc=$?
check "[ $rc -eq 0 ]" "suitA: the poses are the position stream's in the room (5 cm)"

# ------------------------------------------------------ parts lost on the way
start_daemon --scale "$scale" --budget-ms 1000
pport=$("$tool" port)
"$tool" proxy "$pport" "$port" 10 10 10 4 > "$tmp/proxy.out" &
bg+=($!)
n0=$(counter subscribers_total)
"$sub" --from "127.0.0.1:$port" --stream lossy --jsonl "$tmp/lossy.jsonl" --timeout 5 -q &
s1=$!
"$sub" --from "127.0.0.1:$port" --stream clean --jsonl "$tmp/clean.jsonl" --timeout 5 -q &
s2=$!
subscribed $((n0 + 2))
"$send" "$take" --to "127.0.0.1:$pport" --stream lossy --rate 120 --distances default \
  --anchors default -q &
l=$!
"$send" "$take" --to "127.0.0.1:$port" --stream clean --rate 120 --distances default \
  --anchors default -q
wait $l $s1 $s2
cat "$tmp/proxy.out"
show lossy
show clean
check "[ $(counter stream.lossy.frames_out) -gt 150 ] && [ $(lines $tmp/lossy.jsonl) -eq $(counter stream.lossy.frames_out) ]" "lossy suit: still retargeted"
check "[ $(counter stream.lossy.dist_partial) -gt 0 ] && [ $(counter stream.lossy.drop.duplicate) -gt 0 ]" "lossy suit: frames short of a part solved, duplicates counted"
check "served clean 241 $tmp/clean.jsonl" "lossy: the clean suit beside it is served"
"$tool" posecmp "$tmp/clean.jsonl" "$tmp/lossy.jsonl" $cmu room 0.02 2 120 > "$tmp/lossycmp"; rc=$?
cat "$tmp/lossycmp"
# the clean suit measured without noise too: a lost part's pairs keep the
# values of the frame before (8 ms at 120 Hz), so the poses are the clean
# ones up to that motion; fewer frames are compared: the lost ones, and
# each stream's overruns (at least half the take, 120 frames)
check "grep -q 'mean joint error' $tmp/lossycmp && awk '{ for (i = 1; i <= NF; i++) if (\$i == \"error\") exit !(\$(i + 1) <= 20) }' $tmp/lossycmp" "lossy suit: poses within 2 cm of the clean suit's"
stop_daemon

if [ $fails -gt 0 ]; then
  echo "--- retargetd log"; cat "$tmp/retargetd.log"
  echo "$fails failures"; exit 1
fi
echo "all passed"
