#!/usr/bin/env bash
# Runs TF-Grasp on an emulated Cortex-M and prints ONE JSON line:
#   board, grasps (as `tfgrasp detect --json`), instructions (per frame),
#   arena_bytes, stack_bytes, flash_bytes, ram_bytes (and a few details).
#
#   runner/firmware/qemu.sh --board mps2-an500 --model M.tfg --frame F [--crop ROW,COL]
#                           [--rgb RGB | --raw-depth] [--grasps N] [--elf FIRMWARE]
#                           [--blob-image IMG] [--frame-image IMG]
#
# Defaults: the embed-24 int8 model of weights/ (TFGRASP_FIRMWARE_MODEL overrides
# the name) and Cornell pcd0100 from $TFGRASP_SHARED (default ../shared beside the
# repository). Without --elf the firmware is built (cargo build --release).
# --blob-image / --frame-image load the given bytes instead of the image made from
# --model / --frame (to check how the firmware treats a damaged image).
#
# How it works: the host runner (`tfgrasp firmware image`) writes the model as a
# flash image (its int8 matrices paired for the DSP kernel: the same values, the
# same grasps; `--plain-weights` there keeps the stored layout) and the frame as a
# frame image: as `tfgrasp detect` prepares it (crop, hole filling, normalisation),
# or with --raw-depth the whole depth frame in metres, which the firmware crops,
# fills and normalises itself (phase "prepare"); QEMU loads both at the fixed addresses of the
# board's memory.x (-device loader), runs the firmware with semihosting, and
# `tfgrasp firmware report` turns its output into the JSON line.
#
# Instructions: QEMU runs with `-icount shift=0` (virtual time advances 1 ns per
# instruction); the firmware counts SysTick ticks (25 MHz: one per 40
# instructions), including wraps, and calibrates the ratio with a loop of known
# length. "instructions" is the sum over set_input (or prepare), the forward pass
# and post-processing; "instructions_by_phase" splits it.
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
repo=$(cd "$here/../.." && pwd)
shared=${TFGRASP_SHARED:-$repo/../shared}

board=mps2-an500
model=
frame=
rgb=
crop=
raw_depth=
elf=
grasps=5
blob_image=
frame_image=

usage() {
  sed -n '2,7p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//' >&2
  exit 2
}

while [ $# -gt 0 ]; do
  case $1 in
    --board) board=$2; shift 2 ;;
    --model) model=$2; shift 2 ;;
    --frame) frame=$2; shift 2 ;;
    --rgb) rgb=$2; shift 2 ;;
    --crop) crop=$2; shift 2 ;;
    --raw-depth) raw_depth=--raw-depth; shift ;;
    --grasps) grasps=$2; shift 2 ;;
    --elf) elf=$2; shift 2 ;;
    --blob-image) blob_image=$2; shift 2 ;;
    --frame-image) frame_image=$2; shift 2 ;;
    -h|--help) usage ;;
    *) echo "qemu.sh: unknown argument $1" >&2; usage ;;
  esac
done

case $board in
  mps2-an500) target=thumbv7em-none-eabihf; cpu=cortex-m7; blob_addr=0x00080000; frame_addr=0x60000000 ;;
  mps3-an547) target=thumbv8m.main-none-eabihf; cpu=cortex-m55; blob_addr=0x28000000; frame_addr=0x60000000 ;;
  *) echo "qemu.sh: unknown board $board (mps2-an500, mps3-an547)" >&2; exit 2 ;;
esac

[ -n "$model" ] || model=$repo/weights/${TFGRASP_FIRMWARE_MODEL:-trained_c24_d_cornell01.int8.tfg}
[ -n "$frame" ] || frame=$shared/data/cornell/01/pcd0100d.tiff
for f in "$model" "$frame" ${rgb:+"$rgb"} ${blob_image:+"$blob_image"} ${frame_image:+"$frame_image"}; do
  [ -f "$f" ] || { echo "qemu.sh: $f does not exist" >&2; exit 2; }
done
command -v qemu-system-arm >/dev/null ||
  { echo "qemu.sh: qemu-system-arm not found (apt-get install qemu-system-arm)" >&2; exit 2; }

if [ -z "$elf" ]; then
  (cd "$here" && cargo build --release --quiet --target "$target") >&2
  elf=$here/target/$target/release/tfgrasp-firmware
fi
tfgrasp=${TFGRASP_BIN:-$repo/target/release/tfgrasp}
if [ -z "${TFGRASP_BIN:-}" ]; then
  (cd "$repo" && cargo build --release --quiet -p tfgrasp) >&2
fi

tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
"$tfgrasp" firmware image --model "$model" ${crop:+--crop "$crop"} ${rgb:+--rgb "$rgb"} $raw_depth \
  --blob-out "$tmp/blob.img" --frame-out "$tmp/frame.img" "$frame"
[ -z "$blob_image" ] || cp "$blob_image" "$tmp/blob.img"
[ -z "$frame_image" ] || cp "$frame_image" "$tmp/frame.img"

status=0
qemu-system-arm -machine "$board" -cpu "$cpu" -nographic -monitor none -serial none \
  -semihosting-config enable=on,target=native -icount shift=0 \
  -kernel "$elf" \
  -device loader,file="$tmp/blob.img",addr="$blob_addr",force-raw=on \
  -device loader,file="$tmp/frame.img",addr="$frame_addr",force-raw=on \
  >"$tmp/out.txt" 2>"$tmp/err.txt" || status=$?
if [ "$status" -ne 0 ] && ! grep -q '^done' "$tmp/out.txt"; then
  echo "qemu.sh: the firmware failed (exit $status):" >&2
  cat "$tmp/out.txt" "$tmp/err.txt" >&2
  exit 1
fi
"$tfgrasp" firmware report --board "$board" --grasps "$grasps" "$tmp/out.txt"
