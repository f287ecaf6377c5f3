#!/usr/bin/env bash
# Whole-process time of `grasptta generate --grasps 20 --tta offline` on every mesh of a folder
# (default data/hard), for one binary or two side by side (alternated mesh by mesh, so both see
# the same machine state), as a markdown table. Run on an idle machine:
#   crates/cli/benches/generate_hard.sh target/release/grasptta [OLD_BINARY] [MESH_DIR]
set -euo pipefail
new=$1 old=${2:-} dir=${3:-data/hard}
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
seconds() { # binary mesh -> seconds (whole process), or "failed"
  local s e
  s=$(date +%s%N)
  if "$1" generate --object "$2" --grasps 20 --tta offline --seed 0 --out "$out/run" --quiet >/dev/null 2>&1; then
    e=$(date +%s%N)
    echo "scale=2; ($e - $s) / 1000000000" | bc
  else
    echo failed
  fi
}
if [[ -n $old ]]; then
  echo "| mesh | triangles | before (s) | after (s) | speed-up |"
  echo "|---|---|---|---|---|"
else
  echo "| mesh | triangles | seconds |"
  echo "|---|---|---|"
fi
for mesh in "$dir"/*.ply "$dir"/*.obj; do
  [[ -e $mesh ]] || continue
  name=$(basename "${mesh%.*}")
  tris=$(awk -F'\t' -v n="$name" '$1 == n { print $7 }' "$dir/manifest.tsv" 2>/dev/null || true)
  if [[ -n $old ]]; then
    b=$(seconds "$old" "$mesh")
    a=$(seconds "$new" "$mesh")
    ratio=$( [[ $a != failed && $b != failed ]] && echo "scale=1; $b / $a" | bc || echo -)
    echo "| $name | ${tris:--} | $b | $a | ${ratio}× |"
  else
    echo "| $name | ${tris:--} | $(seconds "$new" "$mesh") |"
  fi
done
