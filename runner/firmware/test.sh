#!/usr/bin/env bash
# The firmware's grasps equal the host's, bit for bit: runs qemu.sh and
# `tfgrasp detect --json` on the same model and frames and compares the grasps
# as printed (serde_json prints the shortest text that reads back as the same
# f32, so equal text is equal bits).
#
#   runner/firmware/test.sh [--board mps2-an500|mps3-an547]
#
# Models: the reference-trained embed-24 int8 model (weights/, TFGRASP_FIRMWARE_MODEL
# overrides the file name) on Cornell frames of $TFGRASP_SHARED/data/cornell/01
# (default ../shared beside the repository), an int8 model with random weights
# (`tfgrasp-quantize random-checkpoint`, converted to int8 calibrated on two Cornell
# frames), and two pixel-shuffle models: the runner's default (table-surface input)
# on a Cornell frame and on a simulated frame with holes (`tfgrasp sim
# --export-dataset`, a training seed), both handed over whole (`--raw-depth`: the
# firmware crops, fills and normalises them), and tfgrasp_c24_d_rotmix (mean input)
# on another Cornell frame. The firmware's int8-only core must refuse a float (fp16)
# model, and its image reader damaged images, each with its typed error.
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
  mps3-an547) target=thumbv8m.main-none-eabihf ;;
  *) echo "test.sh: unknown board $board (mps2-an500, mps3-an547)" >&2; exit 2 ;;
esac

[ -d "$cornell" ] || { echo "test.sh: Cornell frames missing: $cornell (set TFGRASP_SHARED)" >&2; exit 1; }
model=$repo/weights/${TFGRASP_FIRMWARE_MODEL:-trained_c24_d_cornell01.int8.tfg}
[ -f "$model" ] || { echo "test.sh: model missing: $model" >&2; exit 1; }

# The host tools, built as the test command builds them: `cargo build -p` would
# resolve other features (the tests' dev-dependencies enable serde's `alloc`) and
# rebuild everything from serde up, where after CI's test step this builds nothing.
(cd "$repo" && cargo test --workspace --release --no-run --quiet)
(cd "$here" && cargo build --release --quiet --target "$target")
export TFGRASP_BIN=$repo/target/release/tfgrasp
elf=$here/target/$target/release/tfgrasp-firmware

tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
quantize=$repo/target/release/tfgrasp-quantize
"$quantize" random-checkpoint --seed 7 -o "$tmp/random.safetensors" >/dev/null
"$quantize" convert "$tmp/random.safetensors" --precision int8 --method minmax \
  --calibrate "cornell:$shared/data/cornell" --calibration-images 2 -o "$tmp/random.tfg" >/dev/null
"$TFGRASP_BIN" sim --scenes 1 --seed 1000000 --export-dataset "$tmp/sim" >/dev/null

grasps_of() {
  grep -o '"grasps":\[[^]]*\]' <<<"$1" || echo "no grasps in: $1"
}

# check M F [CROP] [raw]: compares one case; prints its report line, fails on a
# mismatch. With "raw" the firmware prepares the frame itself.
check() {
  local m=$1 f=$2 crop=${3:-} raw=${4:+--raw-depth} fw host
  fw=$("$here/qemu.sh" --board "$board" --elf "$elf" --model "$m" --frame "$f" ${crop:+--crop "$crop"} $raw)
  host=$("$TFGRASP_BIN" detect --json --model "$m" ${crop:+--crop "$crop"} "$f")
  local name
  name="$(basename "$m") $(basename "$f")${crop:+ crop $crop}${raw:+ prepared on the device}"
  if [ "$(grasps_of "$fw")" = "$(grasps_of "$host")" ]; then
    echo "ok   $name: $(grasps_of "$fw" | grep -o '"row"' | wc -l) grasp(s) equal," \
      "$(grep -o '"instructions":[0-9]*' <<<"$fw" | cut -d: -f2) instructions" \
      "$(grep -o '"prepare":[0-9]*' <<<"$fw" | sed 's/"prepare":/(prepare: /; s/$/)/')"
  else
    echo "FAIL $name"
    echo "  firmware: $(grasps_of "$fw")"
    echo "  host:     $(grasps_of "$host")"
    return 1
  fi
}

# refuse NAME MESSAGE QEMU_ARGS...: the firmware must stop with the typed error whose
# text contains MESSAGE (not run, not panic). Its core is int8 only (no `float`
# feature), so a float model is refused; a damaged image is refused by the firmware's
# image reader.
refuse() {
  local name=$1 message=$2 out
  shift 2
  if out=$("$here/qemu.sh" --board "$board" --elf "$elf" --frame "$cornell/pcd0100d.tiff" "$@" 2>&1); then
    echo "FAIL $name: the firmware ran"
    return 1
  fi
  if grep -q "^error .*$message" <<<"$out"; then
    echo "ok   $name refused: $(grep -o '^error .*' <<<"$out" | head -1)"
  else
    echo "FAIL $name: not refused with \"$message\":"
    echo "$out"
    return 1
  fi
}

# image MAGIC FIELD0 OUT: a 64-byte image header (FIELD0 as printf escapes of its four
# little-endian bytes), no payload.
image() {
  { printf '%s' "$1"; printf "$2"; head -c 56 /dev/zero; } >"$3"
}
image TFGB '\x00\xff\xff\xff' "$tmp/long_blob.img"
image TFGF '\x03\x00\x00\x00' "$tmp/v3_frame.img"
head -c 64 /dev/zero >"$tmp/zero.img"

# Every case and refusal runs concurrently (QEMU emulates on one thread), each into
# its own report; the reports are printed in order.
pids=()
reports=()
# spawn CMD...: runs CMD in the background into a report of its own.
spawn() {
  local report=$tmp/report${#pids[@]}.txt
  "$@" >"$report" 2>&1 &
  pids+=($!)
  reports+=("$report")
}

# FUNCTION|ARGS...: each firmware run and the function that judges it.
runs=(
  "check|$model|$cornell/pcd0100d.tiff|"
  "check|$model|$cornell/pcd0150d.tiff|"
  "check|$model|$cornell/pcd0121d.tiff|250,300"
  "check|$tmp/random.tfg|$cornell/pcd0110d.tiff|"
  "check|$repo/weights/tfgrasp_c24_d_table.int8.tfg|$cornell/pcd0137d.tiff||raw"
  "check|$repo/weights/tfgrasp_c24_d_table.int8.tfg|$tmp/sim/pcd0000d.tiff||raw"
  "check|$repo/weights/tfgrasp_c24_d_rotmix.int8.tfg|$cornell/pcd0100d.tiff|"
  "refuse|fp16 model|runs int8 models only|--model|$repo/weights/tfgrasp_c24_d_table.f16.tfg"
  "refuse|blob image longer than its region|model image is larger than its region|--blob-image|$tmp/long_blob.img"
  "refuse|blob image without its magic|no model image loaded|--blob-image|$tmp/zero.img"
  "refuse|frame image of version 3|frame image version 3|--frame-image|$tmp/v3_frame.img"
)
for run in "${runs[@]}"; do
  IFS='|' read -r -a args <<<"$run"
  spawn "${args[@]}"
done

failed=0
for i in "${!pids[@]}"; do
  wait "${pids[$i]}" || failed=1
  cat "${reports[$i]}"
done
exit $failed
