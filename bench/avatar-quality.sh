#!/usr/bin/env bash
# The avatar quality table of the README: every take of the shared mocap
# folder onto each avatar, ours (edm) against rotation transfer onto the
# same avatar (the source's local rotations through the same rest
# alignment), no --map anywhere.
#   bench/avatar-quality.sh RETARGET_BIN MOCAP_DIR AVATAR.vrm... > table.md
# No deadline (--budget-ms 0): the numbers do not depend on the machine's load.
set -eu
bin=$1
mocap=$2
shift 2
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
num() { sed -n "s/.*$1 *//p" "$2" | awk '{print $1}' | head -1; }
echo "| take | avatar | close-pair error: ours | rotation transfer | ratio | mirrored elbows/knees (frames): ours / rot. | feet on the floor: frames, worst (m): ours / rot. | bone error (m) max |"
echo "|---|---|---|---|---|---|---|---|"
for av in "$@"; do
  a=$(basename "$av" .vrm)
  a=${a%%_vrm_v4}
  a=${a%%_materials_mtoon_UV_Animation_Test}
  for src in "$mocap"/*.bvh; do
    s=$(basename "$src" .bvh)
    "$bin" "$src" --target "$av" -o "$tmp/e.bvh" -q --budget-ms 0 --report >"$tmp/e"
    "$bin" "$src" --target "$av" -o "$tmp/r.bvh" -q --budget-ms 0 --report --method rotations >"$tmp/r"
    ce=$(sed -n 's/.*close-pair error mean *//p' "$tmp/e" | awk '{print $1}')
    cr=$(sed -n 's/.*close-pair error mean *//p' "$tmp/e" | awk '{print $2}')
    me=$(sed -n 's/.*avatar mirrored elbows\/knees *//p' "$tmp/e" | awk '{print $1}')
    mr=$(sed -n 's/.*avatar mirrored elbows\/knees *//p' "$tmp/r" | awk '{print $1}')
    fe=$(sed -n "s/.*on the floor: \([0-9]*\) frames.*worst \([-+0-9.]*\) m/\1, \2/p" "$tmp/e")
    fr=$(sed -n "s/.*on the floor: \([0-9]*\) frames.*worst \([-+0-9.]*\) m/\2/p" "$tmp/r")
    be=$(sed -n 's/.*avatar bone-length error (m) *max //p' "$tmp/e")
    br=$(sed -n 's/.*avatar bone-length error (m) *max //p' "$tmp/r")
    ratio=$(python3 -c "print(f'{$ce / $cr:.2f}' if $cr > 0 else '-')")
    echo "| $s | $a | $ce | $cr | $ratio | $me / $mr | $fe / $fr | $be / $br |"
  done
done
