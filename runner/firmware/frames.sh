#!/usr/bin/env bash
# Runs one model on many frames in QEMU and compares each frame's grasps with
# `tfgrasp detect --json` (as test.sh does), one line a frame:
#   <frame> <instructions> equal|DIFFER
# then the instructions' minimum, median and maximum. Fails if any frame differs.
#
#   runner/firmware/frames.sh [--board mps2-an500|mps3-an547] [--model M.tfg] [--raw-depth] [FRAME ...]
#
# --raw-depth hands each frame over whole: the firmware crops, fills and normalises it
# (see qemu.sh); the prepare phase's instructions then follow each frame's count.
#
# Defaults: the runner's default model (weights/tfgrasp_c24_d_table.int8.tfg) and
# every Cornell depth frame of $TFGRASP_SHARED/data/cornell/01 (default ../shared
# beside the repository). Frames run one after another (about 4 s each, idle).
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
repo=$(cd "$here/../.." && pwd)
shared=${TFGRASP_SHARED:-$repo/../shared}
board=mps2-an500
model=$repo/weights/tfgrasp_c24_d_table.int8.tfg
raw_depth=
frames=()
while [ $# -gt 0 ]; do
  case $1 in
    --board) board=$2; shift 2 ;;
    --model) model=$2; shift 2 ;;
    --raw-depth) raw_depth=--raw-depth; shift ;;
    --*) echo "frames.sh: unknown option $1" >&2; exit 2 ;;
    *) frames+=("$1"); shift ;;
  esac
done
[ ${#frames[@]} -gt 0 ] || frames=("$shared"/data/cornell/01/pcd*d.tiff)
[ -f "${frames[0]}" ] || { echo "frames.sh: no frames (set TFGRASP_SHARED)" >&2; exit 1; }

case $board in
  mps2-an500) target=thumbv7em-none-eabihf ;;
  mps3-an547) target=thumbv8m.main-none-eabihf ;;
  *) echo "frames.sh: unknown board $board (mps2-an500, mps3-an547)" >&2; exit 2 ;;
esac
(cd "$repo" && cargo build --release --quiet -p tfgrasp)
(cd "$here" && cargo build --release --quiet --target "$target")
export TFGRASP_BIN=$repo/target/release/tfgrasp
elf=$here/target/$target/release/tfgrasp-firmware

grasps_of() {
  grep -o '"grasps":\[[^]]*\]' <<<"$1" || echo "no grasps in: $1"
}

counts=()
failed=0
for f in "${frames[@]}"; do
  fw=$("$here/qemu.sh" --board "$board" --elf "$elf" --model "$model" --frame "$f" $raw_depth)
  host=$("$TFGRASP_BIN" detect --json --model "$model" "$f")
  n=$(grep -o '"instructions":[0-9]*' <<<"$fw" | cut -d: -f2)
  prepare=$(grep -o '"prepare":[0-9]*' <<<"$fw" | sed 's/"prepare":/ prepare /' || true)
  if [ "$(grasps_of "$fw")" = "$(grasps_of "$host")" ]; then
    echo "$(basename "$f") $n${prepare} equal"
  else
    echo "$(basename "$f") $n${prepare} DIFFER"
    failed=1
  fi
  counts+=("$n")
done
printf '%s\n' "${counts[@]}" | sort -n | awk '{a[NR] = $1}
  END {printf "%d frames: instructions min %d, median %d, max %d\n", NR, a[1], a[int((NR + 1) / 2)], a[NR]}'
exit $failed
