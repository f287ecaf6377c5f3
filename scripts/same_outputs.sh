#!/usr/bin/env bash
# Checks that two grasptta binaries write the same bytes: `generate` on the bundled real meshes
# (offline and released TTA), a small `table4`, and `evaluate --json` of generated grasps.
# For refactors that must not change behaviour; the recorded timings are left out.
#   scripts/same_outputs.sh OLD_BINARY NEW_BINARY [WORK_DIR]
set -euo pipefail
old=$1 new=$2 work=${3:-$(mktemp -d)}
one() {  # one binary's outputs into $work/$2
  local bin=$1 out=$work/$2
  rm -rf "$out" && mkdir -p "$out"
  "$bin" generate --objects data/objects --grasps 10 --tta offline --quiet --out "$out/offline" >/dev/null
  "$bin" generate --object data/objects/pybullet_mug.obj --grasps 6 --tta released --iterations 20 --quiet --out "$out/released" >/dev/null
  "$bin" table4 --objects data/objects2 --grasps 3 --modes offline,released --iterations 5 --out "$out/table4" >/dev/null 2>&1
  "$bin" evaluate --object data/objects/soda_can.obj --hand-mesh "$out/offline/soda_can/grasp_003.ply" --json \
    | grep -v '"file"' >"$out/evaluate.json"
  # Timings are the one thing allowed to differ.
  find "$out" -name '*.json' -exec sed -i '/"seconds": /d' {} +
}
one "$old" old
one "$new" new
if diff -r "$work/old" "$work/new" >/dev/null; then
  echo "same outputs ($(find "$work/old" -type f | wc -l) files) in $work"
else
  diff -rq "$work/old" "$work/new" | head -20
  echo "outputs differ: $work/old vs $work/new" >&2
  exit 1
fi
