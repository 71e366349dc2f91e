#!/bin/sh
# Crash-safe recording (issue 19): retarget-sub --record / --jsonl killed
# with SIGKILL in the middle of a take, then `retarget-sub --recover`.
#
# The take: a CMU clip looped at its 120 Hz; the recorder is killed once
# 240 frames (2 s of take) are in its BVH, the sender still sending (on a
# loaded machine the daemon may drop some as overrun: the sender goes on
# until 240 have arrived, up to 120 s). Ten minutes of
# take is the same code path (frames go to the file as they come, memory
# does not grow, the disk sync is once a second), so the test checks the
# property on a short take: after kill -9 nothing that was written is lost
# (at most the line being written), every frame in the file before the
# kill is in the recovered take, the recovered BVH reads with our reader
# (retarget), its count is right and its values are the file's.
#   test_record_crash.sh RETARGETD RETARGET_SEND RETARGET_SUB RETARGET BVH
set -u
retargetd=$1 send=$2 sub=$3 retarget=$4 bvh=$5
tmp=$(mktemp -d)
dpid= spid= xpid=
cleanup() {
  for p in $xpid $spid $dpid; do kill "$p" 2>/dev/null; done
  rm -rf "$tmp"
}
trap cleanup EXIT
fails=0
fail() { echo "FAIL: $*"; fails=$((fails + 1)); }
ok() { echo "ok   $*"; }
# frame lines of a BVH that retarget-sub is writing (complete lines after
# the Frame Time line)
frames_in() { awk 'm {n++} /^Frame Time:/ {m=1} END {print n+0}' "$1" 2>/dev/null || echo 0; }

py=/usr/bin/python3
[ -x "$py" ] || py=python3
port=$("$py" -c 'import socket; s=socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
"$retargetd" --listen "127.0.0.1:$port" --control "$tmp/control" >"$tmp/daemon.log" 2>&1 &
dpid=$!
sleep 0.3

"$sub" --from "127.0.0.1:$port" --record "$tmp/take.bvh" --jsonl "$tmp/take.jsonl" -q \
  >"$tmp/sub.out" 2>"$tmp/sub.err" &
spid=$!
sleep 0.5
"$send" "$bvh" --to "127.0.0.1:$port" --stream crash --loop -q &
xpid=$!
end=$(($(date +%s) + 120))
while [ "$(frames_in "$tmp/take.bvh.partial")" -lt 240 ] && [ "$(date +%s)" -lt "$end" ]; do
  sleep 0.1
done
before=$(frames_in "$tmp/take.bvh.partial")
kill -9 "$spid"
wait "$spid" 2>/dev/null
spid=
kill "$xpid" 2>/dev/null
wait "$xpid" 2>/dev/null
xpid=
[ "$before" -ge 240 ] && ok "240 frames recorded before the kill ($before)" ||
  fail "only $before frames after 120 s: $(cat "$tmp/sub.err")"
[ ! -e "$tmp/take.bvh" ] && [ -e "$tmp/take.bvh.partial" ] && [ -e "$tmp/take.jsonl.partial" ] &&
  ok "after kill -9: OUT.partial files, no OUT" || fail "files after the kill: $(ls "$tmp")"
# what was on disk at the kill, for the comparison below
cp "$tmp/take.bvh.partial" "$tmp/killed.bvh"
cp "$tmp/take.jsonl.partial" "$tmp/killed.jsonl"

# a new recording to the same name refuses to start (the take is kept)
"$sub" --from "127.0.0.1:$port" --record "$tmp/take.bvh" --timeout 1 >/dev/null 2>"$tmp/err"
rc=$?
[ $rc -eq 1 ] && grep -q "take.bvh.partial: exists.*--recover" "$tmp/err" &&
  ok "a new take does not overwrite the unfinished one" || fail "new take: exit $rc: $(cat "$tmp/err")"

# recover both
"$sub" --recover "$tmp/take.bvh.partial" 2>"$tmp/rec.err" && ok "--recover BVH: exit 0" ||
  fail "--recover BVH: $(cat "$tmp/rec.err")"
grep -q "take.bvh: [0-9]* frames (.* s) recovered from" "$tmp/rec.err" || fail "--recover message: $(cat "$tmp/rec.err")"
"$sub" --recover "$tmp/take.jsonl.partial" 2>"$tmp/rec2.err" && ok "--recover JSON lines: exit 0" ||
  fail "--recover JSON lines: $(cat "$tmp/rec2.err")"
[ ! -e "$tmp/take.bvh.partial" ] && [ ! -e "$tmp/take.jsonl.partial" ] && ok ".partial files removed" ||
  fail ".partial left: $(ls "$tmp")"

# the recovered BVH: our reader takes it, every frame on disk before the
# kill is there, its values are the file's, the count is right
"$retarget" --method rotations "$tmp/take.bvh" -o "$tmp/check.bvh" -q 2>"$tmp/err" &&
  ok "the recovered BVH reads (retarget)" || fail "the recovered BVH does not read: $(cat "$tmp/err")"
n=$(awk '/^Frames:/{print $2}' "$tmp/take.bvh")
lines=$(frames_in "$tmp/take.bvh")
[ "$n" = "$lines" ] && ok "Frames: $n, the frame lines" || fail "Frames: $n but $lines frame lines"
[ "$n" -ge "$before" ] && ok "every frame before the kill recovered ($n >= $before)" ||
  fail "recovered $n frames, $before were on disk before the kill"
if "$py" - "$tmp/killed.bvh" "$tmp/take.bvh" "$n" <<'PY'
import sys
killed = open(sys.argv[1]).read().split("\n")
rec = open(sys.argv[2]).read().split("\n")
n = int(sys.argv[3])
k = next(i for i, l in enumerate(killed) if l.startswith("Frame Time:"))
r = next(i for i, l in enumerate(rec) if l.startswith("Frame Time:"))
assert killed[:k - 1] == rec[:r - 1], "hierarchy differs"
# the take's own Frame Time, as announced (a float on the wire)
assert rec[r].rstrip() == "Frame Time: 0.0083333", rec[r]
assert killed[k + 1:k + 1 + n] == rec[r + 1:r + 1 + n], "frame lines differ"
# what was cut: nothing, or one torn line at the end
rest = [l for l in killed[k + 1 + n:] if l]
assert len(rest) <= 1, "more than a torn line dropped: %d" % len(rest)
PY
then ok "recovered frames are the file's, only a torn last line dropped"; else fail "recovered frames differ"; fi
# the JSON lines: all parse, one per frame (the two files are written one
# after the other for each pose: the kill may fall between them)
jn=$(wc -l <"$tmp/take.jsonl")
"$py" -c 'import json,sys; [json.loads(l) for l in open(sys.argv[1])]' "$tmp/take.jsonl" &&
  ok "recovered JSON lines parse ($jn)" || fail "recovered JSON lines do not parse"
[ $((jn - n)) -le 1 ] && [ $((n - jn)) -le 1 ] && ok "JSON lines and frames agree ($jn, $n)" ||
  fail "JSON lines $jn, BVH frames $n"

# a torn line and a count that lies (as a kill between a frame and the
# header patch leaves them): recovery keeps the complete frames
head -c -7 "$tmp/take.bvh" | sed 's/^Frames: .*/Frames: 3/' >"$tmp/torn.bvh.partial"
"$sub" --recover "$tmp/torn.bvh.partial" 2>"$tmp/err" || fail "torn: $(cat "$tmp/err")"
[ "$(awk '/^Frames:/{print $2}' "$tmp/torn.bvh")" = $((n - 1)) ] && ok "a torn last line is dropped" ||
  fail "torn: $(cat "$tmp/err")"
# a damaged line in the middle ends the take there
awk -v l=$(( $(grep -n '^Frame Time' "$tmp/take.bvh" | cut -d: -f1) + 11 )) 'NR==l{$0="1 2 x"}1' \
  "$tmp/take.bvh" >"$tmp/bad.bvh.partial"
"$sub" --recover "$tmp/bad.bvh.partial" 2>"$tmp/err" || fail "damaged: $(cat "$tmp/err")"
[ "$(awk '/^Frames:/{print $2}' "$tmp/bad.bvh")" = 10 ] && ok "a damaged line ends the take" ||
  fail "damaged: $(cat "$tmp/err")"
# an existing OUT is not replaced by a recovery
cp "$tmp/torn.bvh" "$tmp/again.bvh"
cp "$tmp/torn.bvh" "$tmp/again.bvh.partial"
"$sub" --recover "$tmp/again.bvh.partial" 2>"$tmp/err"
rc=$?
[ $rc -eq 2 ] && grep -q "again.bvh: exists" "$tmp/err" && [ -e "$tmp/again.bvh.partial" ] &&
  ok "an existing OUT is not replaced" || fail "existing OUT: exit $rc: $(cat "$tmp/err")"
# not a recording: exit 2, named
printf 'hello\n' >"$tmp/junk.partial"
"$sub" --recover "$tmp/junk.partial" 2>"$tmp/err"
rc=$?
[ $rc -eq 2 ] && grep -q "junk.partial: cannot recover" "$tmp/err" && ok "not a recording: exit 2" ||
  fail "junk: exit $rc: $(cat "$tmp/err")"
"$sub" --recover "$tmp/missing.partial" 2>"$tmp/err"
[ $? -eq 2 ] && ok "missing file: exit 2" || fail "missing: $(cat "$tmp/err")"

[ "$fails" -eq 0 ] && echo ok
exit "$fails"
