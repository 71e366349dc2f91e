#!/bin/sh
# bench_smoke: retarget-bench --quick on one bundled take; exit 0 and valid JSON.
# usage: smoke.sh RETARGET-BENCH TAKE.bvh
set -eu
bench=$1
take=$2
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
"$bench" --quick --synthetic 0 --json "$dir/bench.json" "$take" >"$dir/out.txt"
python3 -m json.tool "$dir/bench.json" >/dev/null
grep -q '"name": "ours"' "$dir/bench.json"
grep -q '^  ours ' "$dir/out.txt"
echo "bench_smoke: ok"
