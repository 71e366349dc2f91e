#!/bin/sh
# The README's sensor-suit figure: mean joint error and jitter of the pose
# retargeted from a simulated suit's distances (default 17-node layout, 10%
# dropout, forearms x1.35) against the pose retargeted from the true
# positions of the same take, by noise level (Gaussian, and the UWB-like
# model: --noise-model uwb), with and without 4 room anchors.
#
#   bench/suit-figure.sh [BUILD_DIR] [OUT.png]
#
# Reads the Bandai takes from ../shared/mocap (CC BY-NC: never copied into
# the project); prints the table and writes the PNG with gnuplot (two
# panels: error, jitter ratio; "uwb" is plotted at x = 20).
set -eu
here=$(cd "$(dirname "$0")/.." && pwd)
build=${1:-$here/build}
png=${2:-$here/docs/figures/suit-error.png}
mocap=$here/../shared/mocap
tool=$build/clients/retarget
[ -x "$tool" ] || { echo "suit-figure: $tool not built" >&2; exit 1; }
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

# name file scale units
takes="cmu-13_29|$mocap/cmu-mb_13_29.bvh|*ForeArm=1.35|cmu
cmu-131_03|$mocap/cmu-3dsmax_131_03.bvh|*Elbow=1.35|cmu
bandai-walk|$mocap/dataset-1_walk_normal_001.bvh|LowerArm_*=1.35|cm
bandai-slash|$mocap/dataset-1_slash_normal_001.bvh|LowerArm_*=1.35|cm
bandai-dance|$mocap/dataset-1_dance-short_normal_001.bvh|LowerArm_*=1.35|cm"

# one run: the fitted error, the report's jitter ratio, and the anchored
# error of a second run with anchors
run() { # FILE SCALE UNITS NOISE
  case $4 in
  uwb) nz="--noise-model uwb" x=20 ;;
  *) nz="--noise-mm $4" x=$4 ;;
  esac
  # shellcheck disable=SC2086
  a=$("$tool" "$1" -o "$tmp/o.bvh" -q --budget-ms 0 --scale "$2" --distances default \
      --units "$3" $nz --dropout 0.1 --report |
      awk '/after a rigid fit/ {e=$7} /jitter ratio \(out/ {j=$6} END {print e, j}')
  # shellcheck disable=SC2086
  b=$("$tool" "$1" -o "$tmp/o.bvh" -q --budget-ms 0 --scale "$2" --distances default \
      --units "$3" $nz --dropout 0.1 --anchors default --report |
      awk '/placed by the anchors/ {print $7}')
  echo "$x $a $b"
}

printf '%-14s %6s %10s %8s %10s\n' take noise fitted_m jitter anchored_m
echo "$takes" | while IFS='|' read -r name file scale units; do
  [ -r "$file" ] || { echo "suit-figure: $file missing, skipped" >&2; continue; }
  for n in 0 2 5 10 uwb; do
    r=$(run "$file" "$scale" "$units" "$n")
    set -- $r
    printf '%-14s %6s %10s %8s %10s\n' "$name" "$n" "$2" "$3" "$4"
    echo "$r" >> "$tmp/$name.dat"
  done
done | tee "$tmp/table.txt"

command -v gnuplot >/dev/null || { echo "suit-figure: no gnuplot, no PNG" >&2; exit 0; }
pe=""
pj=""
i=0
for d in "$tmp"/*.dat; do
  [ -e "$d" ] || continue
  t=$(basename "$d" .dat)
  i=$((i + 1))
  pe="$pe '$d' using 1:(\$2*100) with linespoints lc $i pt 7 title '$t, fitted', '$d' using 1:(\$4*100) with linespoints lc $i pt 6 dashtype 2 title '$t, 4 anchors',"
  pj="$pj '$d' using 1:3 with linespoints lc $i pt 7 title '$t',"
done
gnuplot <<GP
set terminal pngcairo size 1100,900 noenhanced
set output '$png'
set multiplot layout 2,1 title 'Suit (17 nodes, 10% dropout) vs true positions, forearms x1.35'
set xlabel 'distance noise (mm, Gaussian sd; 20: the UWB model)'
set xtics ('0' 0, '2' 2, '5' 5, '10' 10, 'uwb' 20)
set ylabel 'mean joint error (cm)'
set key outside right top
set grid
plot ${pe%,}
set ylabel 'jitter ratio (output / source acceleration)'
set logscale y
plot ${pj%,}
unset multiplot
GP
echo "suit-figure: wrote $png"
