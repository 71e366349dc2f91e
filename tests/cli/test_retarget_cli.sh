#!/usr/bin/env bash
# End-to-end checks of the retarget command: happy path, --stats, --help,
# and every bad input the tool must refuse with exit status 2, one message
# naming the file and line, and nothing written.
#   test_retarget_cli.sh RETARGET_BIN DATA_DIR
set -u
bin=$1
data=$2
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
pass=0
fail=0
ok() { pass=$((pass + 1)); echo "ok   $1"; }
ko() { fail=$((fail + 1)); echo "FAIL $1"; }

src=$data/cmu-mb_13_29-short.bvh
frames=$(awk '/^Frames:/{print $2}' "$src")

# --- happy path ---------------------------------------------------------
if "$bin" "$src" -o "$tmp/out.bvh" --scale '*ForeArm=1.35' --stats "$tmp/s.jsonl" -q \
    >"$tmp/stdout" 2>"$tmp/stderr"; then ok "retarget runs"; else ko "retarget runs: $(cat "$tmp/stderr")"; fi
[ -s "$tmp/out.bvh" ] && ok "output written" || ko "output written"
[ "$(awk '/^Frames:/{print $2}' "$tmp/out.bvh")" = "$frames" ] && ok "every frame" || ko "every frame"
[ "$(wc -l <"$tmp/s.jsonl")" -eq "$frames" ] && ok "one stats line per frame" || ko "one stats line per frame"
if python3 - "$tmp/s.jsonl" <<'PY'
import json, sys, math
n = 0
for line in open(sys.argv[1]):
    o = json.loads(line)
    for k in ("frame", "solve_us", "iterations", "stress", "converged", "deadline_hit",
              "flips_repaired", "positions"):
        assert k in o, k
    assert o["frame"] == n
    assert len(o["positions"]) == 31 and all(len(p) == 3 for p in o["positions"])
    assert all(math.isfinite(v) for p in o["positions"] for v in p)
    n += 1
PY
then ok "stats are JSON with every field"; else ko "stats are JSON with every field"; fi
ls "$tmp" | grep -q tmp && ko "no temporary files left" || ok "no temporary files left"
# the shared folder's independent validator, where it is available
checker=$data/../../../shared/mocap/check_bvh.py
if [ -r "$checker" ]; then
  python3 "$checker" "$tmp/out.bvh" >/dev/null 2>&1 && ok "check_bvh.py accepts the output" || ko "check_bvh.py rejects the output"
fi
"$bin" --help | grep -q -- "--scale NAME=F" && ok "--help" || ko "--help"
"$bin" --version | grep -q "retarget" && ok "--version" || ko "--version"
if "$bin" "$src" -o "$tmp/r.bvh" --report -q --budget-ms 0 | grep -q "close-pair error mean"; then
  ok "--report"; else ko "--report"; fi

# --- the portable kernels solve to the same result -----------------------
# RETARGETD_ISA=scalar (the fallback a CPU without AVX2 gets) against the
# kernels this CPU picks, every joint of every frame: the angle between the
# two rotations (and the root's translation in units) within 0.01 degrees;
# measured 0.0022 (LowerBack, frame 17). Not channel by channel: near
# gimbal lock (Spine1 at frame 17 has its middle angle at -87 degrees) two
# rotations 0.002 degrees apart differ by 0.0245 in their first and last
# Euler angles.
"$bin" "$src" -o "$tmp/best.bvh" --scale '*ForeArm=1.35' --budget-ms 0 -q --report >"$tmp/best.rep"
RETARGETD_ISA=scalar "$bin" "$src" -o "$tmp/scalar.bvh" --scale '*ForeArm=1.35' --budget-ms 0 -q \
  --report >"$tmp/scalar.rep"
grep -q "scalar kernels" "$tmp/scalar.rep" && ok "RETARGETD_ISA=scalar: --report names the kernels" ||
  ko "RETARGETD_ISA=scalar: --report names the kernels: $(grep solver "$tmp/scalar.rep")"
if python3 - "$tmp/best.bvh" "$tmp/scalar.bvh" <<'PY'
import sys, math
def load(p):
    lines = open(p).read().split("\n")
    chans = []
    for l in lines:
        t = l.split()
        if t and t[0] in ("ROOT", "JOINT"): name = t[1]
        if t and t[0] == "CHANNELS": chans.append((name, t[2:2 + int(t[1])]))
        if l.startswith("MOTION"): break
    i = next(k for k, l in enumerate(lines) if l.startswith("Frame Time"))
    return chans, [[float(x) for x in l.split()] for l in lines[i + 1:] if l.strip()]
def rot(ax, deg):
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return {"X": [[1, 0, 0], [0, c, -s], [0, s, c]], "Y": [[c, 0, s], [0, 1, 0], [-s, 0, c]],
            "Z": [[c, -s, 0], [s, c, 0], [0, 0, 1]]}[ax]
def mul(a, b): return [[sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]
def joints(chans, fr):
    out, c = [], 0
    for name, cs in chans:
        R, T = [[1, 0, 0], [0, 1, 0], [0, 0, 1]], []
        for ch in cs:
            v = fr[c]; c += 1
            if ch.endswith("rotation"): R = mul(R, rot(ch[0], v))
            else: T.append(v)
        out.append((name, R, T))
    return out
(ca, a), (cb, b) = load(sys.argv[1]), load(sys.argv[2])
assert ca == cb and len(a) == len(b) and a, "skeletons or frame counts"
worst = (0, 0, "")
for f, (fa, fb) in enumerate(zip(a, b)):
    for (n, Ra, Ta), (_, Rb, Tb) in zip(joints(ca, fa), joints(cb, fb)):
        fro = math.sqrt(sum((Ra[i][j] - Rb[i][j]) ** 2 for i in range(3) for j in range(3)))
        d = math.degrees(2 * math.asin(min(1, fro / (2 * math.sqrt(2)))))
        d = max([d] + [abs(x - y) for x, y in zip(Ta, Tb)])
        if d > worst[0]: worst = (d, f, n)
print("# best kernels vs scalar: max %.5f degrees (or units), frame %d, %s" % worst)
sys.exit(0 if worst[0] <= 0.01 else 1)
PY
then ok "portable kernels: same motion as $(awk '/^  solver/{print $(NF-1)}' "$tmp/best.rep")"
else ko "portable kernels: same motion"; fi
if "$bin" "$src" -o "$tmp/paper.bvh" --paper --report -q --budget-ms 0 | grep -q "paper (spectral gradient)"; then
  ok "--paper: --report names the paper's solver"; else ko "--paper: --report names the paper's solver"; fi
# the paper's method is not converged at its 50 iterations a frame, so
# rounding steers it: the same positions only to within its convergence
# error (measured 0.9% of the body height; allowed 2%)
"$bin" "$src" -o "$tmp/paper.bvh" --scale '*ForeArm=1.35' --paper -q --budget-ms 0 --stats "$tmp/paper.jsonl"
RETARGETD_ISA=scalar "$bin" "$src" -o "$tmp/paper-s.bvh" --scale '*ForeArm=1.35' --paper -q \
  --budget-ms 0 --stats "$tmp/paper-s.jsonl"
if python3 - "$tmp/paper.jsonl" "$tmp/paper-s.jsonl" <<'PY'
import json, sys
a = [json.loads(l)["positions"] for l in open(sys.argv[1])]
b = [json.loads(l)["positions"] for l in open(sys.argv[2])]
h = max(max(p[1] for p in f) - min(p[1] for p in f) for f in a)
d = max(sum((x - y) ** 2 for x, y in zip(p, q)) ** 0.5
        for fa, fb in zip(a, b) for p, q in zip(fa, fb))
print("# --paper, best kernels vs scalar: max joint distance %.2f%% of the height" % (100 * d / h))
sys.exit(0 if len(a) == len(b) and d <= 0.02 * h else 1)
PY
then ok "--paper: portable kernels within 2% of the body height"
else ko "--paper: portable kernels within 2% of the body height"; fi
# a simulated sensor suit: distances in, the comparison with positions out
if "$bin" "$src" -o "$tmp/d.bvh" --scale '*ForeArm=1.35' --distances default --units cmu \
    --noise-mm 5 --dropout 0.1 --anchors default --report -q --budget-ms 0 >"$tmp/dist" 2>"$tmp/stderr" &&
  grep -q "17 nodes, 136 pairs, 4 anchors" "$tmp/dist" &&
  awk '/after a rigid fit/ {e = $7} END {exit !(e > 0 && e < 0.03)}' "$tmp/dist"; then
  ok "--distances --report"; else ko "--distances --report: $(cat "$tmp/dist" "$tmp/stderr")"; fi
[ "$(awk '/^Frames:/{print $2}' "$tmp/d.bvh")" = "$frames" ] && ok "--distances: every frame" || ko "--distances: every frame"
# the same seed gives the same output, another seed another
"$bin" "$src" -o "$tmp/d2.bvh" --distances default --units cmu --noise-mm 5 --seed 9 -q --budget-ms 0 &&
  "$bin" "$src" -o "$tmp/d3.bvh" --distances default --units cmu --noise-mm 5 --seed 9 -q --budget-ms 0 &&
  "$bin" "$src" -o "$tmp/d4.bvh" --distances default --units cmu --noise-mm 5 --seed 10 -q --budget-ms 0
cmp -s "$tmp/d2.bvh" "$tmp/d3.bvh" && ok "--seed reproduces" || ko "--seed reproduces"
cmp -s "$tmp/d2.bvh" "$tmp/d4.bvh" && ko "--seed changes the noise" || ok "--seed changes the noise"
# the UWB model: reproducible, reported, links blocked by the body
"$bin" "$src" -o "$tmp/u1.bvh" --distances default --units cmu --noise-model uwb --seed 9 -q --budget-ms 0 &&
  "$bin" "$src" -o "$tmp/u2.bvh" --distances default --units cmu --noise-model uwb --seed 9 -q --budget-ms 0 &&
  cmp -s "$tmp/u1.bvh" "$tmp/u2.bvh" && ! cmp -s "$tmp/u1.bvh" "$tmp/d2.bvh" &&
  ok "--noise-model uwb reproduces" || ko "--noise-model uwb reproduces"
if "$bin" "$src" -o "$tmp/u3.bvh" --distances default --units cmu --noise-model uwb --dropout 0.1 \
    --report -q --budget-ms 0 >"$tmp/uwb" 2>"$tmp/stderr" &&
  awk '/noise uwb \(/ {gsub(/[(%]/, "", $11); b = $11 + 0} END {exit !(b > 5 && b < 95)}' "$tmp/uwb" &&
  grep -q "jitter ratio .* lag" "$tmp/uwb"; then
  ok "--noise-model uwb --report"; else ko "--noise-model uwb --report: $(cat "$tmp/uwb" "$tmp/stderr")"; fi
printf 'Hips Head\nHead LeftHand\nLeftHand Hips\nLeftFoot Head\n' >"$tmp/pairs.txt"
"$bin" "$src" -o "$tmp/d5.bvh" --distances "@$tmp/pairs.txt" -q --budget-ms 0 && ok "--distances @FILE" || ko "--distances @FILE"

# a real pair of morphologies through a map
if "$bin" "$src" -o "$tmp/m.bvh" --target "$data/cmu-3dsmax_131_01-short.bvh" \
    --map "$data/cmu-mb-to-3dsmax.map" -q 2>"$tmp/stderr"; then
  grep -q "LeftElbow" "$tmp/m.bvh" && ok "--target with --map" || ko "--target with --map names"
else ko "--target with --map: $(cat "$tmp/stderr")"; fi

# --- bad input ------------------------------------------------------------
# expect_bad NAME PATTERN ARGS...: exit 2, stderr matches PATTERN, no output
expect_bad() {
  local name=$1 pat=$2
  shift 2
  rm -f "$tmp/bad.bvh" "$tmp/bad.jsonl"
  "$bin" "$@" -o "$tmp/bad.bvh" --stats "$tmp/bad.jsonl" -q >/dev/null 2>"$tmp/err"
  local rc=$?
  if [ $rc -ne 2 ]; then ko "$name: exit $rc, want 2 ($(cat "$tmp/err"))"; return; fi
  if ! grep -Eq -- "$pat" "$tmp/err"; then ko "$name: message '$(cat "$tmp/err")' lacks /$pat/"; return; fi
  if [ "$(wc -l <"$tmp/err")" -gt 2 ]; then ko "$name: more than one message"; return; fi
  if [ -e "$tmp/bad.bvh" ] || [ -e "$tmp/bad.jsonl" ] || ls "$tmp" | grep -q 'tmp[A-Za-z0-9]\{6\}'; then
    ko "$name: something was written"; return; fi
  ok "$name"
}

head_lines=$(grep -n '^MOTION' "$src" | cut -d: -f1)
# Frames says 241, only 10 motion lines
head -n $((head_lines + 12)) "$src" >"$tmp/trunc.bvh"
expect_bad "truncated file" "trunc.bvh:.*(truncated|Frames)" "$tmp/trunc.bvh"
# the count lies the other way
sed 's/^Frames:.*/Frames: 3/' "$src" >"$tmp/lie.bvh"
expect_bad "Frames count that lies" "lie.bvh:[0-9]+:" "$tmp/lie.bvh"
# a NaN in the motion
awk -v l=$((head_lines + 5)) 'NR==l{$3="nan"}1' "$src" >"$tmp/nan.bvh"
expect_bad "NaN in motion" "nan.bvh:$((head_lines + 5)):.*nan" "$tmp/nan.bvh"
awk -v l=$((head_lines + 6)) 'NR==l{$4="1.2.3"}1' "$src" >"$tmp/num.bvh"
expect_bad "unparsable number" "num.bvh:$((head_lines + 6)):.*1\.2\.3" "$tmp/num.bvh"
sed '0,/Xrotation/s//Wrotation/' "$src" >"$tmp/chan.bvh"
expect_bad "unknown channel" "chan.bvh:[0-9]+:.*Wrotation" "$tmp/chan.bvh"
head -n $((head_lines - 1)) "$src" >"$tmp/nomotion.bvh"
expect_bad "no MOTION section" "nomotion.bvh.*MOTION" "$tmp/nomotion.bvh"
python3 - "$tmp/big.bvh" <<'PY'
import sys
n = 130
with open(sys.argv[1], "w") as f:
    f.write("HIERARCHY\nROOT j0\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n")
    for i in range(1, n):
        f.write("JOINT j%d\n{\n OFFSET 0 1 0\n CHANNELS 3 Zrotation Xrotation Yrotation\n" % i)
    f.write("End Site\n{\n OFFSET 0 1 0\n}\n")
    f.write("}\n" * n)
    f.write("MOTION\nFrames: 1\nFrame Time: 0.01\n" + " ".join(["0"] * (3 + 3 * n)) + "\n")
PY
expect_bad "more joints than the limit" "big.bvh:[0-9]+:.*(128|limit)" "$tmp/big.bvh"
expect_bad "missing source file" "nonexistent.bvh" "$tmp/nonexistent.bvh"
expect_bad "target joints do not match, no map" "cmu-3dsmax_131_01-short.bvh.*--map" \
  "$src" --target "$data/cmu-3dsmax_131_01-short.bvh"
expect_bad "--scale that matches no joint" "no joint matches" "$src" --scale 'Tail*=1.2'
expect_bad "--scale zero factor" "positive" "$src" --scale 'LeftForeArm=0'
expect_bad "--scale negative factor" "positive" "$src" --scale 'LeftForeArm=-1.35'
expect_bad "--scale not a number" "not a number" "$src" --scale 'LeftForeArm=big'
expect_bad "bad --method" "method" "$src" --method magic
expect_bad "bad --iters" "iters" "$src" --iters -3
expect_bad "--distances: unknown joint" "no joint \"Nose\"" "$src" --distances Hips,Nose
expect_bad "--distances: one node" "two nodes" "$src" --distances Hips
expect_bad "--noise-mm without --units" "units" "$src" --distances default --noise-mm 5
expect_bad "--anchors without --distances" "need --distances" "$src" --anchors default
expect_bad "bad --anchors" "anchor 2" "$src" --distances default --units cm --anchors '0,1,0;1,2'
expect_bad "bad --dropout" "probability" "$src" --distances default --dropout 1.5
expect_bad "bad --units" "units" "$src" --distances default --units furlongs
expect_bad "bad --noise-model" "gauss or uwb" "$src" --distances default --units cmu --noise-model laser
expect_bad "--noise-model uwb without --units" "units" "$src" --distances default --noise-model uwb
expect_bad "--noise-model uwb with --noise-mm" "noise-mm" "$src" --distances default --units cmu --noise-model uwb --noise-mm 5
expect_bad "--noise-model without --distances" "needs --distances" "$src" --noise-model uwb
printf 'Hips Head LeftHand\n' >"$tmp/badpairs.txt"
expect_bad "bad pairs file" "badpairs.txt:1:" "$src" --distances "@$tmp/badpairs.txt"
printf 'Hips Hips\nnonsense\n' >"$tmp/bad.map"
expect_bad "malformed map" "bad.map:2:" "$src" --target "$data/cmu-3dsmax_131_01-short.bvh" --map "$tmp/bad.map"

# --- what the reader accepts, the writer writes (issue 19) ------------------
# Each of these exits after everything is allocated: under the ASan build a
# leak on the way out (LeakSanitizer) fails them too, as the "frame N: not
# finite" exit once did (that one can no longer be reached from a file: the
# reader bounds every value, so forward kinematics stays finite).
awk -v l=$((head_lines + 4)) 'NR==l{$1="1e122"}1' "$src" >"$tmp/huge.bvh"
expect_bad "--method rotations: a value beyond 1e9" "huge.bvh:$((head_lines + 4)):.*out of range" \
  "$tmp/huge.bvh" --method rotations
sed 's/^Frame Time:.*/Frame Time: 0.00000004/' "$src" >"$tmp/ft.bvh"
expect_bad "Frame Time below 1e-6 s" "ft.bvh:$((head_lines + 2)):.*Frame Time.*out of range" "$tmp/ft.bvh"
# LeftFoot's OFFSET at the limit, then --scale makes the target's 1e10
awk '/OFFSET/{n++; if(n==5){sub(/OFFSET.*/,"OFFSET 0 -1e9 0")}}1' "$src" >"$tmp/off.bvh"
for m in edm rotations; do
  expect_bad "--method $m: a result the writer would refuse" \
    "cannot write the result of .*off.bvh: joint 'LeftFoot': OFFSET" "$tmp/off.bvh" --method $m \
    --scale 'LeftLeg=10'
done
# the limit itself is fine, and what is written reads back
if "$bin" "$tmp/off.bvh" --method rotations -o "$tmp/lim.bvh" -q && "$bin" "$tmp/lim.bvh" -o "$tmp/lim2.bvh" -q
then ok "a value at the limit is written and read back"; else ko "a value at the limit is written and read back"; fi
# an output that cannot be created, after the whole take was retargeted
"$bin" "$src" -o "$tmp/nodir/out.bvh" -q 2>"$tmp/err"
rc=$?
if [ $rc -eq 1 ] && grep -q "nodir/out.bvh" "$tmp/err" && [ "$(wc -l <"$tmp/err")" -eq 1 ]; then
  ok "unwritable output: exit 1, named"
else ko "unwritable output: exit $rc: $(head -c 300 "$tmp/err")"; fi

echo "$pass passed, $fail failed"
[ "$fail" -eq 0 ]
