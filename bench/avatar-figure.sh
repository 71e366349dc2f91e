#!/bin/sh
# The README's avatar figure: a hand on the face, retargeted onto Godette
# (a head about twice a human's) by ours and by rotation transfer, side
# view. No shared take has a hand on the face (the mocap README), so the
# pose is made from the bundled CMU 13_29 fixture: frame 120 with the left
# arm turned (a coordinate search over the shoulder and elbow angles, the
# fingers straight) until the tip of the hand is on the face point
# `retarget --print-map` reports for the source, held for 30 frames.
#
#   bench/avatar-figure.sh [BUILD_DIR] [OUT.png]
set -eu
here=$(cd "$(dirname "$0")/.." && pwd)
build=${1:-$here/build}
png=${2:-$here/docs/figures/avatar-hand-face.png}
tool=$build/clients/retarget
[ -x "$tool" ] || { echo "avatar-figure: $tool not built" >&2; exit 1; }
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
src=$here/tests/data/cmu-mb_13_29-short.bvh
av=$here/tests/data/Godette_vrm_v4.vrm

"$tool" "$src" --target "$av" --print-map >"$tmp/map"
cat >"$tmp/fk.py" <<'PY'
import math

def rot(axis, deg):
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    return {"X": [[1, 0, 0], [0, c, -s], [0, s, c]],
            "Y": [[c, 0, s], [0, 1, 0], [-s, 0, c]],
            "Z": [[c, -s, 0], [s, c, 0], [0, 0, 1]]}[axis]

def mul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]

def app(m, v):
    return [sum(m[i][k] * v[k] for k in range(3)) for i in range(3)]

def parse(path):
    text = open(path).read()
    head, _, motion = text.partition("MOTION")
    tok = head.split()
    joints, stack, i = [], [], 0
    while i < len(tok):
        t = tok[i]
        if t in ("ROOT", "JOINT"):
            joints.append({"name": tok[i + 1], "parent": stack[-1] if stack else -1, "end": None})
            i += 2
        elif t == "End":
            joints.append({"name": None, "parent": stack[-1]})
            i += 2
        elif t == "{":
            stack.append(len(joints) - 1)
            i += 1
        elif t == "}":
            stack.pop()
            i += 1
        elif t == "OFFSET":
            joints[-1]["off"] = [float(x) for x in tok[i + 1:i + 4]]
            i += 4
        elif t == "CHANNELS":
            n = int(tok[i + 1])
            joints[-1]["ch"] = tok[i + 2:i + 2 + n]
            i += 2 + n
        else:
            i += 1
    lines = motion.strip().splitlines()
    frames = [[float(x) for x in l.split()] for l in lines[2:]]
    return head, joints, frames

def fk(joints, row):
    c, P, R = 0, {}, {}
    for k, j in enumerate(joints):
        t, m = list(j["off"]), [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
        for ch in j.get("ch", []):
            v = row[c]
            c += 1
            if ch.endswith("position"):
                t["XYZ".index(ch[0])] = v
            else:
                m = mul(m, rot(ch[0], v))
        p = j["parent"]
        if p < 0:
            P[k], R[k] = t, m
        else:
            d = app(R[p], t)
            P[k] = [P[p][a] + d[a] for a in range(3)]
            R[k] = mul(R[p], m)
    return P, R

def chan_base(joints):
    b, out = 0, {}
    for k, j in enumerate(joints):
        out[k] = b
        b += len(j.get("ch", []))
    return out

def index(joints, name):
    return [j["name"] for j in joints].index(name)
PY

# 1. the pose: the left hand tip on the source's face point
python3 - "$src" "$tmp/map" "$tmp/pose.bvh" <<'PY'
import math, sys
sys.path.insert(0, sys.argv[2].rsplit("/", 1)[0])
from fk import *
head, joints, frames = parse(sys.argv[1])
face = None
for l in open(sys.argv[2]):
    if l.startswith("surface face"):
        face = [float(x) for x in l.split("+")[1].split()]
base = chan_base(joints)
row = list(frames[120])
for n in ("LeftHand", "LeftFingerBase", "LeftHandIndex1", "LThumb"):
    k = index(joints, n)
    for c in range(len(joints[k].get("ch", []))):
        row[base[k] + c] = 0.0
hj, tj = index(joints, "Head"), index(joints, "LeftHandIndex1") + 1  # its End Site
def gap(r):
    P, R = fk(joints, r)
    f = [P[hj][a] + app(R[hj], face)[a] for a in range(3)]
    return math.dist(f, P[tj])
chans = [base[index(joints, "LeftArm")] + c for c in range(3)] + \
        [base[index(joints, "LeftForeArm")] + c for c in range(3)]
best, step = gap(row), 40.0
while step > 0.01:
    for c in chans:
        for s in (-1, 1):
            row[c] += s * step
            g = gap(row)
            if g < best:
                best = g
            else:
                row[c] -= s * step
    step *= 0.7
print(f"source: hand tip {best:.4f} units from the face", file=sys.stderr)
with open(sys.argv[3], "w") as o:
    o.write(head + "MOTION\nFrames: 30\nFrame Time: 0.0083333\n")
    for _ in range(30):
        o.write(" ".join(f"{v:.6f}" for v in row) + "\n")
PY

# 2. onto the avatar, both ways
"$tool" "$tmp/pose.bvh" --target "$av" -o "$tmp/edm.bvh" -q --budget-ms 0
"$tool" "$tmp/pose.bvh" --target "$av" -o "$tmp/rot.bvh" -q --budget-ms 0 --method rotations

# 3. side views (Z across, Y up) of the last frame, the face and hand tip marked
python3 - "$tmp" "$tmp/map" <<'PY'
import math, sys
sys.path.insert(0, sys.argv[1])
from fk import *
tmp = sys.argv[1]
surf = {}
for l in open(sys.argv[2]):
    if l.startswith("surface "):
        w = l.split()
        surf[w[1]] = [float(x) for x in w[3:6]]
for kind in ("edm", "rot"):
    head, joints, frames = parse(f"{tmp}/{kind}.bvh")
    P, R = fk(joints, frames[-1])
    rest = {}
    for k, j in enumerate(joints):  # offsets only: the rest pose in place
        q = j["parent"]
        rest[k] = j["off"] if q < 0 else [rest[q][a] + j["off"][a] for a in range(3)]
    names = {j["name"]: k for k, j in enumerate(joints) if j["name"]}
    with open(f"{tmp}/{kind}.bones", "w") as o:
        for k, j in enumerate(joints):
            fingers = ("Thumb", "Index", "Middle", "Ring", "Little")
            pn = joints[j["parent"]]["name"] if j["parent"] >= 0 else ""
            if j["parent"] >= 0 and not any(f in (j["name"] or pn) for f in fingers):
                a, b = P[j["parent"]], P[k]
                o.write(f"{a[2]} {a[1]}\n{b[2]} {b[1]}\n\n")
    pts = {}
    for s, bone in (("face", "head"), ("headTop", "head"), ("leftHandTip", "leftHand")):
        b = names[bone]
        v = [surf[s][a] - rest[b][a] for a in range(3)]
        w = app(R[b], v)
        pts[s] = [P[b][a] + w[a] for a in range(3)]
    with open(f"{tmp}/{kind}.pts", "w") as o:
        for s in ("face", "leftHandTip"):
            o.write(f"{pts[s][2]} {pts[s][1]}\n")
    d = math.dist(pts["face"], pts["leftHandTip"])
    print(f"{kind}: hand tip {d:.3f} m from the face")
    open(f"{tmp}/{kind}.gap", "w").write(f"{d:.3f}")
PY
ge=$(cat "$tmp/edm.gap")
gr=$(cat "$tmp/rot.gap")
gnuplot <<EOF
set terminal pngcairo size 1000,560 font "sans,11"
set output "$png"
set multiplot layout 1,2 title "Godette (VRM 0.x), left hand on the face in the source (CMU 13\\\\_29 frame 120, arm posed); side view"
set size ratio -1
set xrange [-0.5:0.5]
set yrange [0:1.4]
set xlabel "z (m)"
set ylabel "y (m)"
set key top left
set title "ours (EDM): hand tip $ge m from the face"
plot "$tmp/edm.bones" with lines lw 2 lc rgb "#1f77b4" title "bones", \
     "$tmp/edm.pts" every ::0::0 with points pt 7 ps 1.5 lc rgb "#d62728" title "face", \
     "$tmp/edm.pts" every ::1::1 with points pt 5 ps 1.3 lc rgb "#2ca02c" title "left hand tip"
set title "rotation transfer: hand tip $gr m from the face"
plot "$tmp/rot.bones" with lines lw 2 lc rgb "#7f7f7f" title "bones", \
     "$tmp/rot.pts" every ::0::0 with points pt 7 ps 1.5 lc rgb "#d62728" title "face", \
     "$tmp/rot.pts" every ::1::1 with points pt 5 ps 1.3 lc rgb "#2ca02c" title "left hand tip"
unset multiplot
EOF
echo "wrote $png"
