#!/usr/bin/env bash
# Real consumers of the avatar outputs: Blender (Debian's blender package,
# headless) imports the BVH (its BVH importer) and the VRM Animation (as
# glTF, its glTF importer); the joint positions it computes must equal ours
# (forward kinematics of our BVH, computed here independently of the tool)
# at every frame to 1e-4 of the avatar's height. Exit 77 (skip) only when
# blender is not installed. Measured worst over every joint and frame:
# BVH 2e-6 m, VRMA (float32 rotations) 3e-5 m, i.e. 1.7e-5 of the height.
#   test_blender_avatar.sh RETARGET_BIN DATA_DIR
set -u
bin=$1
data=$2
here=$(cd "$(dirname "$0")" && pwd)
command -v blender >/dev/null 2>&1 || { echo "skip: blender is not installed"; exit 77; }
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
pass=0
fail=0
ok() { pass=$((pass + 1)); echo "ok   $1"; }
ko() { fail=$((fail + 1)); echo "FAIL $1"; }

src=$data/cmu-mb_13_29-short.bvh
for av in Godette_vrm_v4 VRMC_materials_mtoon_UV_Animation_Test; do
  # no deadline: both runs solve every frame the same on a loaded machine
  "$bin" "$src" --target "$data/$av.vrm" -o "$tmp/$av.bvh" -q --budget-ms 0 || { ko "$av: retarget"; continue; }
  "$bin" "$src" --target "$data/$av.vrm" -o "$tmp/$av.vrma" -q --budget-ms 0 || { ko "$av: retarget vrma"; continue; }
  # Blender on a loaded machine: no time limit, the test has none
  if blender --background --factory-startup --python "$here/blender_avatar.py" -- \
    "$tmp/$av.json" "$tmp/$av.bvh" "$tmp/$av.vrma" 120 >"$tmp/$av.log" 2>&1 && [ -s "$tmp/$av.json" ]; then
    ok "$av: Blender imports the BVH and the VRMA"
  else
    ko "$av: Blender imports the BVH and the VRMA: $(tail -20 "$tmp/$av.log")"
    continue
  fi
  vrm0=0
  [ "$av" = Godette_vrm_v4 ] && vrm0=1
  if python3 - "$tmp/$av.bvh" "$tmp/$av.json" "$vrm0" <<'PY'
import json, math, sys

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

# our BVH: hierarchy, then forward kinematics of every frame
tok = open(sys.argv[1]).read().split()
joints, stack, i = [], [], 0
while tok[i] != "MOTION":
    t = tok[i]
    if t in ("ROOT", "JOINT"):
        joints.append({"name": tok[i + 1], "parent": stack[-1] if stack else -1})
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
nf = int(tok[i + 2])
vals = [float(x) for x in tok[i + 6:]]
nch = sum(len(j.get("ch", [])) for j in joints)
assert len(vals) == nf * nch
ours = []
for f in range(nf):
    row, c, P, R = vals[f * nch:(f + 1) * nch], 0, {}, {}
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
    ours.append({j["name"]: P[k] for k, j in enumerate(joints) if j["name"]})
rest = [ours[0]]  # height from the rest: offsets only
ys = []
P = {}
for k, j in enumerate(joints):
    P[k] = j["off"] if j["parent"] < 0 else [P[j["parent"]][a] + j["off"][a] for a in range(3)]
    ys.append(P[k][1])
H = max(ys) - min(ys)
tol = 1e-4 * H

got = json.load(open(sys.argv[2]))
vrm0 = sys.argv[3] == "1"
bad = 0
for kind in ("bvh", "vrma"):
    fr = got[kind]
    if len(fr) != nf:
        print(f"{kind}: Blender has {len(fr)} frames, we wrote {nf}")
        bad += 1
        continue
    worst, where = 0.0, ""
    for f in range(nf):
        for name, p in ours[f].items():
            q = fr[f].get(name)
            if q is None:
                print(f"{kind}: no joint {name} in Blender")
                sys.exit(1)
            if kind == "vrma" and vrm0:  # VRMA is in VRM 1.0's frame
                q = [-q[0], q[1], -q[2]]
            e = math.dist(p, q)
            if e > worst:
                worst, where = e, f"{name} frame {f}"
    print(f"{kind}: {nf} frames x {len(ours[0])} joints, worst {worst:.3g} m "
          f"({worst / H:.2g} of the height {H:.3f} m) at {where}")
    bad += worst > tol
sys.exit(1 if bad else 0)
PY
  then ok "$av: Blender's joint positions equal ours to 1e-4 of the height"
  else ko "$av: Blender's joint positions equal ours to 1e-4 of the height"
  fi
done
echo "$pass passed, $fail failed"
[ "$fail" -eq 0 ]
