#!/usr/bin/env bash
# Metrics of the same grasps by `grasptta evaluate` and by the reference's pipeline
# (metrics_reference.py), one after the other per object, then compare_reference.py.
#   crates/metrics/benches/side_by_side.sh OBJECTS_DIR GRASPS_DIR OUT_DIR
# GRASPS_DIR/<name>/ holds the hand meshes of OBJECTS_DIR/<name>.obj, as
# `grasptta generate --objects OBJECTS_DIR --out GRASPS_DIR` writes them (grasp_*.ply), or as
# export_set_hands.py writes a `grasptta synth` set's (grasp_*.obj).
set -euo pipefail
objects=$1 grasps=$2 out=$3
here=$(dirname "$0")
bin=${GRASPTTA:-target/release/grasptta}
mkdir -p "$out"
pairs=() one=() two=()
for mesh in "$objects"/*.obj; do
  name=$(basename "$mesh" .obj)
  dir="$out/hands/$name"
  mkdir -p "$dir"
  cp "$grasps/$name"/grasp_* "$dir/" 2>/dev/null || continue
  s=$(date +%s%N); RAYON_NUM_THREADS=1 "$bin" evaluate --object "$mesh" --dir "$dir" --json > "$out/$name.ours.json"; e=$(date +%s%N)
  one+=("$(( (e - s) / 1000000 )).e-3")
  s=$(date +%s%N); "$bin" evaluate --object "$mesh" --dir "$dir" --json > /dev/null; e=$(date +%s%N)
  two+=("$(( (e - s) / 1000000 )).e-3")
  python3 "$here/metrics_reference.py" "$mesh" "$dir" --json "$out/$name.ref.json" > "$out/$name.ref.log" 2>&1
  pairs+=("$out/$name.ours.json:$out/$name.ref.json")
done
echo "== grasptta on 1 thread"
python3 "$here/compare_reference.py" "${pairs[@]}" --seconds "${one[@]}"
echo "== grasptta on 2 threads"
python3 "$here/compare_reference.py" "${pairs[@]}" --seconds "${two[@]}" | tail -1
