#!/bin/sh
# The README's sensor-suit figure: mean joint error of the pose retargeted
# from a simulated suit's distances (default 17-node layout, 10% dropout,
# forearms x1.35) against the pose retargeted from the true positions of
# the same take, by noise level, with and without 4 room anchors.
#
#   bench/suit-figure.sh [BUILD_DIR] [OUT.png]
#
# Reads the Bandai takes from ../shared/mocap (CC BY-NC: never copied into
# the project); prints the table and writes the PNG with gnuplot.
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

printf '%-14s %6s %10s %10s\n' take noise_mm fitted_m anchored_m
echo "$takes" | while IFS='|' read -r name file scale units; do
  [ -r "$file" ] || { echo "suit-figure: $file missing, skipped" >&2; continue; }
  for n in 0 2 5 10; do
    a=$("$tool" "$file" -o "$tmp/o.bvh" -q --budget-ms 0 --scale "$scale" --distances default \
        --units "$units" --noise-mm "$n" --dropout 0.1 --report |
        awk '/after a rigid fit/ {print $7}')
    b=$("$tool" "$file" -o "$tmp/o.bvh" -q --budget-ms 0 --scale "$scale" --distances default \
        --units "$units" --noise-mm "$n" --dropout 0.1 --anchors default --report |
        awk '/placed by the anchors/ {print $7}')
    printf '%-14s %6s %10s %10s\n' "$name" "$n" "$a" "$b"
    echo "$n $a $b" >> "$tmp/$name.dat"
  done
done | tee "$tmp/table.txt"

command -v gnuplot >/dev/null || { echo "suit-figure: no gnuplot, no PNG" >&2; exit 0; }
plots=""
i=0
for d in "$tmp"/*.dat; do
  [ -e "$d" ] || continue
  t=$(basename "$d" .dat)
  i=$((i + 1))
  plots="$plots '$d' using 1:(\$2*100) with linespoints lc $i pt 7 title '$t, fitted', '$d' using 1:(\$3*100) with linespoints lc $i pt 6 dashtype 2 title '$t, 4 anchors',"
done
gnuplot <<GP
set terminal pngcairo size 1000,520 noenhanced
set output '$png'
set title 'Suit (17 nodes, 10% dropout) vs true positions, forearms x1.35'
set xlabel 'distance noise (mm, Gaussian sd)'
set ylabel 'mean joint error (cm)'
set key outside right top
set grid
plot ${plots%,}
GP
echo "suit-figure: wrote $png"
