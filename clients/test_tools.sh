#!/bin/sh
# retarget-send and retarget-sub as commands: --help, bad input (exit 2,
# one line naming what was wrong), and with retargetd on a free loopback
# port: a take recorded as BVH + JSON lines, finished cleanly by SIGINT;
# --timeout with nobody answering (exit 1, nothing written).
#   test_tools.sh RETARGETD RETARGET_SEND RETARGET_SUB BVH RETARGETCTL
# Nothing here waits a fixed time for something to happen: each step polls
# the daemon's counters (retargetctl) for what it needs, up to 60 s.
set -u
retargetd=$1 send=$2 sub=$3 bvh=$4 ctl=$5
tmp=$(mktemp -d)
dpid=
cleanup() { [ -n "$dpid" ] && kill "$dpid" 2>/dev/null; rm -rf "$tmp"; }
trap cleanup EXIT
fails=0
fail() { echo "FAIL: $*"; fails=$((fails + 1)); }

# expect STATUS PATTERN CMD...: exit status and a message on stderr
expect() {
  want=$1 pat=$2
  shift 2
  "$@" >"$tmp/out" 2>"$tmp/err"
  got=$?
  [ "$got" -eq "$want" ] || fail "$* exited $got, not $want: $(cat "$tmp/err")"
  [ -z "$pat" ] || grep -q -- "$pat" "$tmp/err" "$tmp/out" || fail "$*: no '$pat' in: $(cat "$tmp/err")"
}

expect 0 "Usage: retarget-send" "$send" --help
expect 0 "Usage: retarget-sub" "$sub" --help
expect 0 "retarget-send (retargetd)" "$send" --version
expect 2 "no BVH file given" "$send"
expect 2 "cannot open" "$send" "$tmp/missing.bvh"
printf 'HIERARCHY\nROOT a\n{\nOFFSET 0 0 nan\n}\n' >"$tmp/bad.bvh"
expect 2 "bad.bvh:4" "$send" "$tmp/bad.bvh"
expect 2 "--rate: 'fast'" "$send" "$bvh" --rate fast
expect 2 "--units: 'furlong'" "$send" "$bvh" --units furlong
expect 2 "port '0'" "$send" "$bvh" --to 127.0.0.1:0
expect 2 "unknown option '--bogus'" "$sub" --bogus
expect 2 "--count: 'x'" "$sub" --count x
expect 2 "--record needs rotations" "$sub" --record "$tmp/x.bvh" --content positions
expect 1 "cannot create" "$sub" --record "$tmp/no/such/dir/x.bvh"

py=/usr/bin/python3
[ -x "$py" ] || py=python3
port=$("$py" -c 'import socket; s=socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')

# nobody answering: exit 1 after --timeout, no file (nor temporary) left
expect 1 "no pose from 127.0.0.1:$port (the daemon never answered)" \
  "$sub" --from "127.0.0.1:$port" --timeout 0.5 --record "$tmp/none.bvh" --jsonl "$tmp/none.jsonl"
[ -z "$(ls "$tmp" | grep '^none')" ] || fail "files left behind: $(ls "$tmp")"

# counter NAME: the daemon's counter; until SECONDS CONDITION: poll it
counter() { "$ctl" --control "$tmp/control" counters 2>/dev/null | awk -v k="$1" '$1 == k { print $2 }'; }
until_() {
  end=$(($(date +%s) + $1))
  until eval "$2"; do
    [ "$(date +%s)" -lt "$end" ] || return 1
    sleep 0.05
  done
}
: >"$tmp/empty.conf" # not this machine's /etc/retargetd
"$retargetd" --config "$tmp/empty.conf" --listen "127.0.0.1:$port" --control "$tmp/control" \
  >"$tmp/daemon.log" 2>&1 &
dpid=$!
until_ 60 '[ -S "$tmp/control" ]' || fail "retargetd did not start in 60 s: $(cat "$tmp/daemon.log")"
"$sub" --from "127.0.0.1:$port" --record "$tmp/out.bvh" --jsonl "$tmp/out.jsonl" >"$tmp/sub.out" 2>"$tmp/sub.err" &
spid=$!
until_ 60 '[ "$(counter subscribers)" = 1 ]' || fail "retarget-sub did not subscribe in 60 s"
"$send" "$bvh" --to "127.0.0.1:$port" --stream tools --count 120 -q || fail "retarget-send exited $?"
# every frame taken in, solved or replaced by the next (overrun: a stalled
# daemon), and every pose solved sent to the subscriber
until_ 60 '[ "$(counter stream.tools.frames_in)" = 120 ] &&
  [ $(($(counter stream.tools.frames_out) + $(counter stream.tools.drop.overrun))) -eq 120 ] &&
  [ "$(counter stream.tools.poses_sent)" = "$(counter stream.tools.frames_out)" ]' ||
  fail "the daemon did not take in and solve the 120 frames in 60 s"
out=$(counter stream.tools.frames_out)
kill -INT "$spid"
wait "$spid"
rc=$?
[ "$rc" -eq 0 ] || fail "retarget-sub after SIGINT exited $rc: $(cat "$tmp/sub.err")"
[ -z "$(ls "$tmp" | grep 'tmp')" ] || fail "temporary files left: $(ls "$tmp")"
n=$(wc -l <"$tmp/out.jsonl" 2>/dev/null || echo 0)
# the poses it had read when SIGINT came: at most the $out the daemon sent
# it (all 120 less those dropped as overrun: a stalled daemon), and fewer
# when SIGINT finds it behind (what it had not read is not written; that
# every pose sent is recorded is retargetd_cli's, which ends by --timeout)
[ "$n" -ge 1 ] && [ "$n" -le "$out" ] || fail "JSON lines: $n, not 1 to the $out poses sent"
# (the count is padded with spaces: it was patched in place while recording)
grep -Eq "^Frames: $n *\$" "$tmp/out.bvh" || fail "BVH: no 'Frames: $n'"
grep -q "^ROOT Hips" "$tmp/out.bvh" || fail "BVH: no ROOT Hips"
grep -q "End Site" "$tmp/out.bvh" || fail "BVH: no End Sites"
"$py" - "$tmp/out.jsonl" <<'PY' || fail "JSON lines do not parse"
import json, sys
seq = [json.loads(l) for l in open(sys.argv[1])]
s = [p["sequence"] for p in seq]
assert all(a < b for a, b in zip(s, s[1:])) and s[-1] < 120, "sequences"
for p in seq:
    assert p["stream"] == "tools" and p["njoints"] == 31
    assert len(p["rotations"]) == 31 and len(p["positions"]) == 31
    assert set(p["solver"]) == {"iterations", "stress", "solve_us", "deadline_hit",
                                "flips_repaired", "converged"}
    # receive_ns is the kernel's receive timestamp (CLOCK_REALTIME) moved to
    # CLOCK_MONOTONIC with an offset read at run time; a slewing wall clock
    # can move it by microseconds: allow 2 ms against the sender's clock
    assert p["capture_ns"] <= p["receive_ns"] + 2_000_000, "capture after receive"
    assert p["receive_ns"] <= p["publish_ns"] <= p["local_ns"], "clock order"
PY
grep -q "stopped: $n poses from 1 stream" "$tmp/sub.err" || fail "summary: $(cat "$tmp/sub.err")"

[ "$fails" -eq 0 ] && echo ok
exit "$fails"
