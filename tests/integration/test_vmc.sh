#!/usr/bin/env bash
# VMC out (retargetd --vmc-out, [vmc-out NAME]) received by two Marionettes
# that are not ours: liblo's oscdump (every message's address and type
# tags, one bundle per frame, the bone set = the avatar's humanoid bones)
# and vmc_decode.pl (Protocol::OSC, a Perl OSC implementation: rebuilds the
# world joint positions from the bones and the avatar's rest and compares
# them with the poses of our protocol, every bundle, 1e-4 of the height).
#   test_vmc.sh RETARGETD RETARGETCTL RETARGET-SEND RETARGET-SUB RETARGET RDT-TOOL DATA_DIR
set -u
rd=$1 ctl=$2 send=$3 sub=$4 offline=$5 tool=$6 data=$7
here=$(dirname "$0")
take=$data/cmu-mb_13_29-short.bvh
tmp=$(mktemp -d /tmp/rdvmc.XXXXXX)
fails=0
dpid=
opid=
cleanup() {
  [ -n "$opid" ] && kill "$opid" 2>/dev/null
  [ -n "$dpid" ] && kill "$dpid" 2>/dev/null
  wait 2>/dev/null
  rm -rf "$tmp"
}
trap cleanup EXIT
. "$here/cli_lib.sh"

for need in oscdump perl; do
  command -v $need >/dev/null || { echo "FAIL $need missing: scripts/install-deps --tests"; exit 1; }
done
perl -MProtocol::OSC -e 1 2>/dev/null ||
  { echo "FAIL Protocol::OSC missing (libprotocol-osc-perl): scripts/install-deps --tests"; exit 1; }

# a bad --vmc-out is refused with the value named
"$rd" --config /dev/null --control "$tmp/c0" --vmc-out 127.0.0.1:99999 2>"$tmp/err"; rc=$?
check "[ $rc -eq 2 ] && grep -q 'vmc-out.*99999' $tmp/err" "--vmc-out with a bad port: exit 2, named"
printf '[vmc-out a]\nto = nowhere\n' >"$tmp/bad.conf"
"$rd" --config "$tmp/bad.conf" --control "$tmp/c0" 2>"$tmp/err"; rc=$?
check "[ $rc -eq 2 ] && grep -q 'bad.conf.*vmc-out a.*to' $tmp/err" "[vmc-out] to = nowhere: exit 2, file and key named"

"$offline" "$take" --target "$data/Godette_vrm_v4.vrm" -o "$tmp/godette.bvh" -q --budget-ms 0
dport=$("$tool" port) pport=$("$tool" port)
oscdump -L "$dport" >"$tmp/dump.txt" 2>&1 &
opid=$!
perl "$here/vmc_decode.pl" "$pport" 3 z "$tmp/godette.bvh" "$tmp/vr.jsonl" - >"$tmp/dec.txt" 2>&1 &
ppid=$!
# one Marionette for every stream (--vmc-out), one for stream vr only
port=$("$tool" port)
printf '[vmc-out perl]\nto = 127.0.0.1:%s\nstream = vr\n' "$pport" >"$tmp/vmc.conf"
"$rd" --config "$tmp/vmc.conf" --listen "127.0.0.1:$port" --control "$tmp/control" \
  --target "$data/Godette_vrm_v4.vrm" --vmc-out "127.0.0.1:$dport" 2>>"$tmp/retargetd.log" &
dpid=$!
for _ in $(seq 100); do [ -S "$tmp/control" ] && break; sleep 0.05; done
for _ in $(seq 100); do grep -q ready "$tmp/dec.txt" && break; sleep 0.05; done
"$sub" --from "127.0.0.1:$port" --stream vr --jsonl "$tmp/vr.jsonl" --timeout 1.5 -q &
spid=$!
sleep 0.3
# 30 Hz: a frame period leaves room on a loaded machine
"$send" "$tmp/godette.bvh" --to "127.0.0.1:$port" --stream vr --rate 30 -q
"$send" "$tmp/godette.bvh" --to "127.0.0.1:$port" --stream other --rate 30 -n 10 -q
wait "$spid"
wait "$ppid"; prc=$?
sleep 0.3
show vr
cat "$tmp/dec.txt"
check "[ $prc -eq 0 ]" "Protocol::OSC: every bundle's world joints within 1e-4 of the height of our protocol's pose, local positions the rest offsets"
check "served vr 241 $tmp/vr.jsonl" "vr served on our protocol"
vr_out=$(counter stream.vr.frames_out) other_out=$(counter stream.other.frames_out)
n_perl=$(counter "vmc_out_bundles{to=\"127.0.0.1:$pport\"}")
n_dump=$(counter "vmc_out_bundles{to=\"127.0.0.1:$dport\"}")
echo "# vr $vr_out other $other_out perl $n_perl oscdump $n_dump"
check "[ \"$n_perl\" = \"$vr_out\" ] && [ \"$n_dump\" = $((vr_out + other_out)) ]" \
  "a bundle per published frame: [vmc-out perl] stream vr only, --vmc-out every stream"
kill "$opid"; wait "$opid" 2>/dev/null; opid=

# the bones a bundle must name: the avatar's humanoid bones by Unity's names
grep -E '^\s*(ROOT|JOINT) ' "$tmp/godette.bvh" | awk '{ print $2 }' |
  sed -e 's/^leftThumbProximal$/LeftThumbIntermediate/' -e 's/^rightThumbProximal$/RightThumbIntermediate/' \
      -e 's/^leftThumbMetacarpal$/LeftThumbProximal/' -e 's/^rightThumbMetacarpal$/RightThumbProximal/' \
      -e 's/^\(.\)/\U\1/' | sort >"$tmp/bones.want"
nb=$(grep -c . "$tmp/bones.want")
# dump_check DUMP N WHAT: oscdump's lines are VMC's messages, in N bundles
# of Root/Pos first, the nb humanoid bones once each, OK and T. oscdump
# prints "TIMETAG ADDRESS TYPES ARGS" for a bundle's messages (the receive
# time for an immediate bundle: one per bundle)
dump_check() {
  local dump=$1 n=$2 what=$3 bad_lines ngroups nfail
  bad_lines=$(grep -cvE '^[0-9a-f]{8}\.[0-9a-f]{8} (/VMC/Ext/(Root|Bone)/Pos sfffffff "[A-Za-z]+"( -?[0-9.]+(e[-+][0-9]+)?| -?nan| -?inf){7}|/VMC/Ext/OK i 1|/VMC/Ext/T f [0-9.]+)$' "$dump")
  check "[ $bad_lines -eq 0 ]" "$what: every message in a bundle, address and type tags as VMC's (Root/Bone sfffffff, OK i, T f)"
  grep -vE '^[0-9a-f]{8}\.[0-9a-f]{8} ' "$dump" | head -3
  awk -v want="$tmp/bones.want" -v nb="$nb" '
    BEGIN { while ((getline l < want) > 0) w[l] = 1 }
    function done() {
      if (tt == "") return
      n++
      if (root != 1 || ok != 1 || t != 1 || nbone != nb || bad) fail++
    }
    $1 != tt { done(); tt = $1; root = ok = t = nbone = bad = 0; delete seen }
    $2 == "/VMC/Ext/Root/Pos" { root++; if (nbone) bad = 1 }
    $2 == "/VMC/Ext/Bone/Pos" { b = $4; gsub(/"/, "", b); if (!(b in w) || (b in seen)) bad = 1; seen[b] = 1; nbone++ }
    $2 == "/VMC/Ext/OK" { ok++ }
    $2 == "/VMC/Ext/T" { t++ }
    END { done(); printf "%d %d\n", n, fail + 0 }' "$dump" >"$tmp/groups"
  read -r ngroups nfail <"$tmp/groups"
  echo "# $what: $ngroups bundles, $nfail not as wanted, $nb bones each"
  check "[ $ngroups -eq $n ] && [ $nfail -eq 0 ]" \
    "$what: one bundle per frame ($n), each Root/Pos first, the $nb humanoid bones once each, OK and T"
}
dump_check "$tmp/dump.txt" "$n_dump" "retargetd --vmc-out to oscdump"
stop_daemon

# retarget-send --vmc: the take as a Performer, to oscdump
sport=$("$tool" port)
oscdump -L "$sport" >"$tmp/send.txt" 2>&1 &
opid=$!
sleep 0.3
"$send" "$tmp/godette.bvh" --vmc "127.0.0.1:$sport" --rate 60 -n 60 -q; rc=$?
sleep 0.3
kill "$opid"; wait "$opid" 2>/dev/null; opid=
check "[ $rc -eq 0 ]" "retarget-send --vmc exits 0"
dump_check "$tmp/send.txt" 60 "retarget-send --vmc to oscdump"
"$send" "$tmp/godette.bvh" --vmc "127.0.0.1:$sport" --distances default -q 2>"$tmp/err"; rc=$?
check "[ $rc -eq 2 ] && grep -q 'vmc.*distances' $tmp/err" "retarget-send --vmc --distances: exit 2, said why"
printf 'HIERARCHY\nROOT a\n{\n OFFSET 0 0 0\n CHANNELS 3 Xposition Yposition Zposition\n End Site\n {\n  OFFSET 0 1 0\n }\n}\nMOTION\nFrames: 1\nFrame Time: 0.01\n0 0 0\n' >"$tmp/blob.bvh"
"$send" "$tmp/blob.bvh" --vmc "127.0.0.1:$sport" -q 2>"$tmp/err"; rc=$?
check "[ $rc -eq 2 ] && grep -q 'blob.bvh' $tmp/err" "retarget-send --vmc of a skeleton with no humanoid: exit 2, the file named"
cat "$tmp/err"

# retarget-send --vmc -> retarget-sub --vmc (liblo both ways): the recorded
# BVH is the take. A VRM 1.0 avatar faces +Z as the recording does, so the
# joints must agree (float32 on the wire: 1e-5 of the height)
"$offline" "$take" --target "$data/VRMC_materials_mtoon_UV_Animation_Test.vrm" -o "$tmp/v1.bvh" -q --budget-ms 0
rport=$("$tool" port)
"$sub" --vmc "127.0.0.1:$rport" --record "$tmp/rec.bvh" --jsonl "$tmp/rec.jsonl" --timeout 2 -q &
spid=$!
sleep 0.3
"$send" "$tmp/v1.bvh" --vmc "127.0.0.1:$rport" --rate 120 -q
wait "$spid"; rc=$?
check "[ $rc -eq 0 ] && [ \"$(lines "$tmp/rec.jsonl")\" = 241 ]" "retarget-sub --vmc: a JSON line per bundle (241)"
# Unity's bone names back to VRM's
sed -E -e '/^\s*(ROOT|JOINT) /{s/ LeftThumbIntermediate$/ leftThumbProximal/;s/ RightThumbIntermediate$/ rightThumbProximal/;s/ LeftThumbProximal$/ leftThumbMetacarpal/;s/ RightThumbProximal$/ rightThumbMetacarpal/;s/(ROOT|JOINT) (.)/\1 \l\2/}' \
  "$tmp/rec.bvh" >"$tmp/rec-vrm.bvh"
"$tool" bvhcmp "$tmp/v1.bvh" "$tmp/rec-vrm.bvh" 1e-5 >"$tmp/cmp" 2>&1; rc=$?
cat "$tmp/cmp"
check "[ $rc -eq 0 ]" "retarget-sub --vmc --record: every frame's joints those of the take sent (1e-5 of the height)"

# hostile OSC to retarget-sub --vmc (vmc_hostile.pl, Protocol::OSC): truncated,
# wrong type tags, NaN, unknown bones, outside a bundle, nested, 800
# duplicates, zeros: only the 8 frames that are frames are taken
hport=$("$tool" port)
"$sub" --vmc "127.0.0.1:$hport" --jsonl "$tmp/h.jsonl" --record "$tmp/h.bvh" --timeout 1.5 2>"$tmp/h.err" &
spid=$!
sleep 0.3
perl "$here/vmc_hostile.pl" "$hport"
wait "$spid"; rc=$?
cat "$tmp/h.err"
check "[ $rc -eq 0 ] && [ \"$(lines "$tmp/h.jsonl")\" = 8 ] && grep -q '^Frames: 8$' $tmp/h.bvh" \
  "retarget-sub --vmc under hostile OSC: the 8 good frames recorded, the rest dropped"
check "grep -q '8 VMC bundles of bones from 15 datagrams (3 not OSC, .*1 of unknown bones)' $tmp/h.err" \
  "retarget-sub --vmc counts what it dropped"

if [ $fails -gt 0 ]; then
  echo "--- retargetd log"; cat "$tmp/retargetd.log"
  echo "$fails failures"; exit 1
fi
echo "all passed"
