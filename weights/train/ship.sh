#!/usr/bin/env bash
# Turns a trained state_dict into the shipped blobs and measures them, as a model card
# reports them.
#
#   bash weights/train/ship.sh weights/train/runs/RECIPE/foldK/model.pt NAME
#
# Writes weights/NAME.int8.tfg and weights/NAME.f16.tfg, then prints:
#   1. int8 and fp16 against the f32 checkpoint on the 80 shared Cornell images and the
#      23 Jacquard images (`tfgrasp-quantize check`, a gap of at most one image; the
#      script stops when Cornell's is larger);
#   2. `tfgrasp sim --scenes 200` with the int8 blob on the validation scenes (seeds
#      2,000,000-2,000,199, never trained on) and on the evaluation scenes (seeds 1-200).
# int8 activation scales are calibrated on 16 training images: the first 8 exported
# training scenes (seeds >= 1,000,000, `tfgrasp sim --export-dataset`) and the first 8
# Cornell images of the run's training split (the ids not in `held_out` of the `log.jsonl`
# beside MODEL.pt), so held-out images stay unseen. Both kinds: scales calibrated on
# simulated scenes alone clip Cornell activations (a network of `c24s-rot-mix-boxinit`
# fell from 47 to 24 of 80 Cornell images in int8 that way; 48 with both).
set -euo pipefail
repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)
cd "$repo"
[ $# -eq 2 ] || { echo "usage: $0 MODEL.pt NAME" >&2; exit 2; }
model=$1 name=$2
shared=${TFGRASP_SHARED:-$repo/../shared}
bin=${TFGRASP_BIN:-$repo/target/release}
[ -x "$bin/tfgrasp" ] && [ -x "$bin/tfgrasp-quantize" ] ||
  cargo build --release -p tfgrasp -p tfgrasp-quantize
sim_calib=weights/train/cache/calibration_sim_1000000_16
if [ ! -f "$sim_calib/DONE" ]; then
  "$bin/tfgrasp" sim --export-dataset "$sim_calib" --seed 1000000 --scenes 16
  touch "$sim_calib/DONE"
fi
calib=$(mktemp -d)
trap 'rm -rf "$calib"' EXIT
log=$(dirname "$model")/log.jsonl
python3 - "$shared/data/cornell" "$sim_calib" "$log" "$calib" <<'PY'
import json, os, pathlib, sys
cornell, sim, log, out = map(pathlib.Path, sys.argv[1:])
held = set()
if log.exists():
    for line in log.read_text().splitlines():
        rec = json.loads(line)
        if rec.get("event") == "start":
            held = set(rec.get("held_out", []))
def ids(root):
    return sorted({p.name[:7] for p in root.glob("**/pcd*d.tiff")})
picked = [(sim, i) for i in ids(sim)[:8]]
picked += [(cornell, i) for i in ids(cornell) if i not in held][:8]
for root, i in picked:
    for f in root.glob(f"**/{i}*"):
        os.symlink(f.resolve(), out / f.name)  # simulated ids are below pcd0100
PY
"$bin/tfgrasp-quantize" convert "$model" --precision int8 --calibrate "cornell:$calib" \
  --output "weights/$name.int8.tfg"
"$bin/tfgrasp-quantize" convert "$model" --precision f16 --output "weights/$name.f16.tfg"

# Cornell within one image is what a shipped model must meet (the script stops otherwise);
# the Jacquard gap is reported either way.
for precision in int8 f16; do
  for dataset in "cornell:$shared/data/cornell" "jacquard:$shared/data/jacquard"; do
    echo "== check $precision on $dataset"
    "$bin/tfgrasp-quantize" check "$model" "weights/$name.$precision.tfg" \
      --dataset "$dataset" --tolerance-images 1 ||
      [ "${dataset%%:*}" = jacquard ]
  done
done
for seed in 2000000 1; do
  echo "== tfgrasp sim --model weights/$name.int8.tfg --scenes 200 --seed $seed"
  "$bin/tfgrasp" sim --model "weights/$name.int8.tfg" --scenes 200 --seed "$seed"
done
