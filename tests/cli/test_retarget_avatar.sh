#!/usr/bin/env bash
# End-to-end checks of retarget onto VRM avatars: no --map needed for the
# CMU fixtures (and the shared Bandai takes when ../shared is there), BVH
# and VRM Animation output, --print-map, and the bad input refused with
# exit status 2, a message naming the file, and nothing written.
#   test_retarget_avatar.sh RETARGET_BIN DATA_DIR [SHARED_MOCAP_DIR]
set -u
bin=$1
data=$2
shared=${3:-}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
pass=0
fail=0
ok() { pass=$((pass + 1)); echo "ok   $1"; }
ko() { fail=$((fail + 1)); echo "FAIL $1"; }

godette=$data/Godette_vrm_v4.vrm
vrm1=$data/VRMC_materials_mtoon_UV_Animation_Test.vrm
checker=$data/../../../shared/mocap/check_bvh.py

# --- every fixture onto both avatars, no map -----------------------------
for src in "$data"/cmu-*-short.bvh; do
  s=$(basename "$src" .bvh)
  frames=$(awk '/^Frames:/{print $2}' "$src")
  for av in "$godette" "$vrm1"; do
    a=$(basename "$av" .vrm)
    out=$tmp/$s-$a.bvh
    if "$bin" "$src" --target "$av" -o "$out" -q --report >"$tmp/rep" 2>"$tmp/err"; then
      ok "$s onto $a"
    else
      ko "$s onto $a: $(cat "$tmp/err")"
      continue
    fi
    [ "$(awk '/^Frames:/{print $2}' "$out")" = "$frames" ] && ok "$s onto $a: every frame" ||
      ko "$s onto $a: every frame"
    grep -q '^ROOT hips' "$out" && grep -q 'JOINT leftUpperArm' "$out" &&
      ok "$s onto $a: VRM bone names" || ko "$s onto $a: VRM bone names"
    if [ -r "$checker" ]; then
      python3 "$checker" "$out" >/dev/null 2>&1 && ok "$s onto $a: check_bvh.py accepts it" ||
        ko "$s onto $a: check_bvh.py rejects it"
    fi
    # the avatar's bones exactly (the report measures the written motion's
    # forward kinematics against the avatar's rest)
    e=$(sed -n 's/.*avatar bone-length error (m) *max //p' "$tmp/rep")
    python3 -c "import sys; sys.exit(0 if float('$e') <= 1e-6 else 1)" 2>/dev/null &&
      ok "$s onto $a: bones exact ($e m)" || ko "$s onto $a: bones exact ($e)"
  done
done
ls "$tmp" | grep -q '\.tmp' && ko "no temporary files left" || ok "no temporary files left"

# --- shared takes (Bandai: CC BY-NC, never copied here) ------------------
if [ -n "$shared" ] && [ -d "$shared" ]; then
  for src in "$shared"/*.bvh; do
    s=$(basename "$src" .bvh)
    "$bin" "$src" --target "$godette" -o "$tmp/shared.bvh" -q --iters 5 2>"$tmp/err" &&
      ok "shared $s onto Godette, no --map" || ko "shared $s onto Godette: $(cat "$tmp/err")"
  done
else
  echo "skip shared takes (no shared mocap folder)"
fi

# --- --print-map ---------------------------------------------------------
src=$data/cmu-3dsmax_131_01-short.bvh
if "$bin" "$src" --target "$godette" --print-map >"$tmp/map" 2>"$tmp/err"; then
  ok "--print-map runs"
else
  ko "--print-map runs: $(cat "$tmp/err")"
fi
grep -q '^source skeleton: cmu-3dsmax' "$tmp/map" && ok "--print-map names the family" ||
  ko "--print-map names the family"
grep -Eq '^leftUpperArm +LeftShoulder +driven' "$tmp/map" && ok "--print-map: leftUpperArm <- LeftShoulder" ||
  ko "--print-map: leftUpperArm <- LeftShoulder"
grep -Eq '^upperChest' "$tmp/map" && ko "--print-map lists a bone neither has" ||
  ok "--print-map leaves out bones neither side has"

# --- VRM Animation -------------------------------------------------------
src=$data/cmu-mb_13_29-short.bvh
frames=$(awk '/^Frames:/{print $2}' "$src")
"$bin" "$src" --target "$vrm1" -o "$tmp/a.vrma" -q && ok ".vrma by extension" || ko ".vrma by extension"
"$bin" "$src" --target "$godette" -o "$tmp/b.anim" --format vrma -q && ok "--format vrma" || ko "--format vrma"
for f in "$tmp/a.vrma:53" "$tmp/b.anim:45"; do
  if python3 - "${f%%:*}" "${f##*:}" "$frames" <<'PY'
import json, struct, sys
path, nbones, frames = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
b = open(path, "rb").read()
magic, ver, length = struct.unpack("<III", b[:12])
assert magic == 0x46546C67 and ver == 2 and length == len(b), "GLB header"
jl, jt = struct.unpack("<II", b[12:20])
assert jt == 0x4E4F534A and jl % 4 == 0
j = json.loads(b[20:20 + jl])
bl, bt = struct.unpack("<II", b[20 + jl:28 + jl])
assert bt == 0x004E4942 and 28 + jl + bl == len(b)
assert j["buffers"][0]["byteLength"] <= bl
ext = j["extensions"]["VRMC_vrm_animation"]
assert ext["specVersion"] == "1.0"
hb = ext["humanoid"]["humanBones"]
assert len(hb) == nbones and "hips" in hb and "leftHand" in hb
assert "VRMC_vrm_animation" in j["extensionsUsed"]
an = j["animations"][0]
assert len(an["channels"]) == nbones + 1
for c in an["channels"]:
    s = an["samplers"][c["sampler"]]
    assert j["accessors"][s["input"]]["count"] == frames
    assert j["accessors"][s["output"]]["count"] == frames
    assert c["target"]["path"] in ("rotation", "translation")
# every view inside the buffer
for v in j["bufferViews"]:
    assert v["byteOffset"] + v["byteLength"] <= j["buffers"][0]["byteLength"]
PY
  then ok "$(basename "${f%%:*}"): a well-formed VRMA"; else ko "$(basename "${f%%:*}"): a well-formed VRMA"; fi
done

# --- bad input: exit 2, the file named, nothing written ------------------
expect_bad() { # name regex args...
  local name=$1 re=$2
  shift 2
  rm -f "$tmp/bad.out"
  "$bin" "$@" -o "$tmp/bad.out" -q >"$tmp/stdout" 2>"$tmp/stderr"
  local rc=$?
  if [ $rc -eq 2 ] && grep -Eq "$re" "$tmp/stderr" && [ ! -e "$tmp/bad.out" ]; then
    ok "$name"
  else
    ko "$name (rc $rc, $(head -c 300 "$tmp/stderr"))"
  fi
}
head -c 4096 "$godette" >"$tmp/cut.vrm"
expect_bad "truncated VRM" "cut.vrm: .*truncated" "$src" --target "$tmp/cut.vrm"
printf '{"asset":{"version":"2.0"},\n"nodes":[}' >"$tmp/broken.gltf"
expect_bad "JSON error" "broken.gltf: JSON error at line 2" "$src" --target "$tmp/broken.gltf"
printf '{"asset":{"version":"2.0"},"nodes":[{"name":"root"}]}' >"$tmp/bare.gltf"
expect_bad "plain glTF without humanoid names" "bare.gltf: cannot find the humanoid bones hips" \
  "$src" --target "$tmp/bare.gltf"
# a plain glTF whose node names say nothing, with a node map: hips -> spine
# -> head, legs and arms (15 nodes n0..n14)
cat >"$tmp/plain.gltf" <<'JS'
{"asset":{"version":"2.0"},"nodes":[
{"name":"n0","translation":[0,1,0],"children":[1,3,6]},{"name":"n1","translation":[0,0.1,0],"children":[2,9,12]},
{"name":"n2","translation":[0,0.5,0]},
{"name":"n3","translation":[0.1,-0.1,0],"children":[4]},{"name":"n4","translation":[0,-0.4,0],"children":[5]},
{"name":"n5","translation":[0,-0.4,0]},
{"name":"n6","translation":[-0.1,-0.1,0],"children":[7]},{"name":"n7","translation":[0,-0.4,0],"children":[8]},
{"name":"n8","translation":[0,-0.4,0]},
{"name":"n9","translation":[0.2,0.4,0],"children":[10]},{"name":"n10","translation":[0.3,0,0],"children":[11]},
{"name":"n11","translation":[0.25,0,0]},
{"name":"n12","translation":[-0.2,0.4,0],"children":[13]},{"name":"n13","translation":[-0.3,0,0],"children":[14]},
{"name":"n14","translation":[-0.25,0,0]}]}
JS
printf 'n0 hips\nn1 spine\nn2 head\nn3 leftUpperLeg\nn4 leftLowerLeg\nn5 leftFoot\nn6 rightUpperLeg\nn7 rightLowerLeg\nn8 rightFoot\nn9 leftUpperArm\nn10 leftLowerArm\nn11 leftHand\nn12 rightUpperArm\nn13 rightLowerArm\nn14 rightHand\n' >"$tmp/plain.map"
expect_bad "plain glTF, names that say nothing" "plain.gltf: cannot find the humanoid bones hips" \
  "$src" --target "$tmp/plain.gltf"
if "$bin" "$src" --target "$tmp/plain.gltf" --target-map "$tmp/plain.map" -o "$tmp/plain.bvh" -q 2>"$tmp/err" &&
  grep -q '^ROOT hips' "$tmp/plain.bvh" && [ "$(grep -c JOINT "$tmp/plain.bvh")" -eq 14 ]; then
  ok "--target-map names a plain glTF's humanoid nodes"
else
  ko "--target-map names a plain glTF's humanoid nodes: $(cat "$tmp/err")"
fi
expect_bad "--target-map on a VRM" "names its own humanoid bones" "$src" --target "$godette" \
  --target-map "$tmp/plain.map"
expect_bad "--target-map without an avatar" "needs --target" "$src" --target-map "$tmp/plain.map"

# a source whose names say nothing: the required bones it lacks, listed
sed -E 's/(ROOT|JOINT) (.*)/\1 x\2/' "$src" >"$tmp/odd.bvh"
expect_bad "unmappable source" "odd.bvh: cannot find the humanoid bones hips, spine, head, leftUpperLeg" \
  "$tmp/odd.bvh" --target "$godette"
expect_bad "--format vrma without an avatar" "needs --target AVATAR" "$src" --format vrma
expect_bad "bad --format" "not bvh or vrma" "$src" --target "$godette" --format fbx
printf 'xHips tail\n' >"$tmp/tail.map"
expect_bad "map to a bone that does not exist" "'tail' is not a VRM humanoid bone" \
  "$tmp/odd.bvh" --target "$godette" --map "$tmp/tail.map"
# --map completes what the names do not say
awk '$1 == "ROOT" || $1 == "JOINT" {n = $2; sub(/^x/, "", n); print $2, n}' "$tmp/odd.bvh" >"$tmp/odd.names"
python3 - "$tmp/odd.names" >"$tmp/odd.map" <<'PY'
import sys
mb = {"Hips": "hips", "Spine": "spine", "Spine1": "chest", "Neck1": "neck", "Head": "head",
      "LeftUpLeg": "leftUpperLeg", "LeftLeg": "leftLowerLeg", "LeftFoot": "leftFoot",
      "RightUpLeg": "rightUpperLeg", "RightLeg": "rightLowerLeg", "RightFoot": "rightFoot",
      "LeftArm": "leftUpperArm", "LeftForeArm": "leftLowerArm", "LeftHand": "leftHand",
      "RightArm": "rightUpperArm", "RightForeArm": "rightLowerArm", "RightHand": "rightHand"}
for line in open(sys.argv[1]):
    x, n = line.split()
    if n in mb:
        print(x, mb[n])
PY
if "$bin" "$tmp/odd.bvh" --target "$godette" --map "$tmp/odd.map" -o "$tmp/odd-out.bvh" -q 2>"$tmp/err"; then
  ok "--map completes an unmappable source"
else
  ko "--map completes an unmappable source: $(cat "$tmp/err")"
fi
"$bin" "$tmp/odd.bvh" --target "$godette" --map "$tmp/odd.map" --print-map | grep -q '^source skeleton: map' &&
  ok "--print-map: family 'map'" || ko "--print-map: family 'map'"

echo "$pass passed, $fail failed"
[ "$fail" -eq 0 ]
