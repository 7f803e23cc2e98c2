#!/usr/bin/env bash
# Turns a trained state_dict into the shipped blobs and measures them, as a model card
# reports them.
#
#   bash weights/train/ship.sh weights/train/runs/RECIPE/foldK/model.pt NAME
#
# Writes weights/NAME.int8.tfg and weights/NAME.f16.tfg, then prints:
#   1. int8 and fp16 against the f32 checkpoint on the 80 shared Cornell images and the
#      23 Jacquard images (`tfgrasp-quantize check`, a gap of at most one image);
#   2. `tfgrasp sim --scenes 200` with the int8 blob on the validation scenes (seeds
#      2,000,000-2,000,199, never trained on) and on the evaluation scenes (seeds 1-200).
# int8 activation scales are calibrated on the first 16 exported training scenes
# (seeds >= 1,000,000, `tfgrasp sim --export-dataset`), so no Cornell image is used for
# calibration and held-out images stay unseen.
set -euo pipefail
repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)
cd "$repo"
[ $# -eq 2 ] || { echo "usage: $0 MODEL.pt NAME" >&2; exit 2; }
model=$1 name=$2
shared=${TFGRASP_SHARED:-$repo/../shared}
bin=${TFGRASP_BIN:-$repo/target/release}
[ -x "$bin/tfgrasp" ] && [ -x "$bin/tfgrasp-quantize" ] ||
  cargo build --release -p tfgrasp -p tfgrasp-quantize
calib=weights/train/cache/calibration_sim_1000000_16
if [ ! -f "$calib/DONE" ]; then
  "$bin/tfgrasp" sim --export-dataset "$calib" --seed 1000000 --scenes 16
  touch "$calib/DONE"
fi

"$bin/tfgrasp-quantize" convert "$model" --precision int8 --calibrate "cornell:$calib" \
  --output "weights/$name.int8.tfg"
"$bin/tfgrasp-quantize" convert "$model" --precision f16 --output "weights/$name.f16.tfg"

for precision in int8 f16; do
  for dataset in "cornell:$shared/data/cornell" "jacquard:$shared/data/jacquard"; do
    echo "== check $precision on $dataset"
    "$bin/tfgrasp-quantize" check "$model" "weights/$name.$precision.tfg" \
      --dataset "$dataset" --tolerance-images 1
  done
done
for seed in 2000000 1; do
  echo "== tfgrasp sim --model weights/$name.int8.tfg --scenes 200 --seed $seed"
  "$bin/tfgrasp" sim --model "weights/$name.int8.tfg" --scenes 200 --seed "$seed"
done
