#!/usr/bin/env bash
# The firmware's grasps equal the host's, bit for bit: runs qemu.sh and
# `tfgrasp detect --json` on the same model and frames and compares the grasps
# as printed (serde_json prints the shortest text that reads back as the same
# f32, so equal text is equal bits).
#
#   runner/firmware/test.sh [--board mps2-an500]
#
# Models: the reference-trained embed-24 int8 model (weights/, TFGRASP_FIRMWARE_MODEL
# overrides the file name) on Cornell frames of $TFGRASP_SHARED/data/cornell/01
# (default ../shared beside the repository), an int8 model with random weights
# (`tfgrasp-quantize random-checkpoint`, converted to int8 calibrated on two Cornell
# frames), and the runner's default model (pixel-shuffle layout) on one frame.
# Fails, never skips, when data or QEMU is missing.
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
repo=$(cd "$here/../.." && pwd)
shared=${TFGRASP_SHARED:-$repo/../shared}
cornell=$shared/data/cornell/01
board=mps2-an500
[ "${1:-}" = "--board" ] && board=$2

case $board in
  mps2-an500) target=thumbv7em-none-eabihf ;;
  *) echo "test.sh: unknown board $board" >&2; exit 2 ;;
esac

[ -d "$cornell" ] || { echo "test.sh: Cornell frames missing: $cornell (set TFGRASP_SHARED)" >&2; exit 1; }
model=$repo/weights/${TFGRASP_FIRMWARE_MODEL:-trained_c24_d_cornell01.int8.tfg}
[ -f "$model" ] || { echo "test.sh: model missing: $model" >&2; exit 1; }

(cd "$repo" && cargo build --release --quiet -p tfgrasp -p tfgrasp-quantize)
(cd "$here" && cargo build --release --quiet --target "$target")
export TFGRASP_BIN=$repo/target/release/tfgrasp
elf=$here/target/$target/release/tfgrasp-firmware

tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
quantize=$repo/target/release/tfgrasp-quantize
"$quantize" random-checkpoint --seed 7 -o "$tmp/random.safetensors" >/dev/null
"$quantize" convert "$tmp/random.safetensors" --precision int8 --method minmax \
  --calibrate "cornell:$shared/data/cornell" --calibration-images 2 -o "$tmp/random.tfg" >/dev/null

grasps_of() {
  grep -o '"grasps":\[[^]]*\]' <<<"$1" || echo "no grasps in: $1"
}

failed=0
# MODEL FRAME [CROP]
check() {
  local m=$1 f=$2 crop=${3:-} fw host
  fw=$("$here/qemu.sh" --board "$board" --elf "$elf" --model "$m" --frame "$f" ${crop:+--crop "$crop"})
  host=$("$TFGRASP_BIN" detect --json --model "$m" ${crop:+--crop "$crop"} "$f")
  local name
  name="$(basename "$m") $(basename "$f")${crop:+ crop $crop}"
  if [ "$(grasps_of "$fw")" = "$(grasps_of "$host")" ]; then
    echo "ok   $name: $(grasps_of "$fw" | grep -o '"row"' | wc -l) grasp(s) equal," \
      "$(grep -o '"instructions":[0-9]*' <<<"$fw" | cut -d: -f2) instructions"
  else
    echo "FAIL $name" >&2
    echo "  firmware: $(grasps_of "$fw")" >&2
    echo "  host:     $(grasps_of "$host")" >&2
    failed=1
  fi
}

check "$model" "$cornell/pcd0100d.tiff"
check "$model" "$cornell/pcd0150d.tiff"
check "$model" "$cornell/pcd0121d.tiff" 250,300
check "$tmp/random.tfg" "$cornell/pcd0110d.tiff"
# The runner's default model: our own network, of the pixel-shuffle PatchExpand layout.
check "$repo/weights/tfgrasp_c24_d_simmix.int8.tfg" "$cornell/pcd0137d.tiff"
exit $failed
