#!/usr/bin/env bash
# Where a frame's instructions go on the emulated Cortex-M7: the firmware built
# with the `profile` feature samples the interrupted program counter every
# 400,000 instructions (SysTick under -icount shift=0); llvm-addr2line maps the
# samples to functions (inlined frames included). Prints the share of samples by
# innermost function and by the core function below the forward pass.
#
#   runner/firmware/profile.sh [--model M.tfg] [--frame F]     (needs llvm-addr2line)
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
repo=$(cd "$here/../.." && pwd)
shared=${TFGRASP_SHARED:-$repo/../shared}
model=$repo/weights/${TFGRASP_FIRMWARE_MODEL:-trained_c24_d_cornell01.int8.tfg}
frame=$shared/data/cornell/01/pcd0100d.tiff
while [ $# -gt 0 ]; do
  case $1 in
    --model) model=$2; shift 2 ;;
    --frame) frame=$2; shift 2 ;;
    *) echo "profile.sh: unknown argument $1" >&2; exit 2 ;;
  esac
done
command -v llvm-addr2line >/dev/null || { echo "profile.sh: llvm-addr2line not found" >&2; exit 2; }

(cd "$here" && cargo build --release --quiet --features profile)
(cd "$repo" && cargo build --release --quiet -p tfgrasp)
elf=$here/target/thumbv7em-none-eabihf/release/tfgrasp-firmware
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
"$repo/target/release/tfgrasp" firmware image --model "$model" \
  --blob-out "$tmp/blob.img" --frame-out "$tmp/frame.img" "$frame"
qemu-system-arm -machine mps2-an500 -cpu cortex-m7 -nographic -monitor none -serial none \
  -semihosting-config enable=on,target=native -icount shift=0 -kernel "$elf" \
  -device loader,file="$tmp/blob.img",addr=0x00080000,force-raw=on \
  -device loader,file="$tmp/frame.img",addr=0x60000000,force-raw=on >"$tmp/out.txt"
awk '/^sample/ {print "0x" $2}' "$tmp/out.txt" | llvm-addr2line -e "$elf" -a -f -i -C >"$tmp/sym.txt"

# Each sample: an address line, then (function, file:line) pairs, innermost first.
awk '
  function flush() {
    if (n == 0) return
    inner[f[1]]++
    below = f[n]
    for (i = n; i >= 1; i--) if (f[i] ~ /tfgrasp_core::forward::run/) { below = (i > 1 ? f[i - 1] : f[i]); break }
    outer[below]++
    total++
    n = 0
  }
  /^0x/ { flush(); odd = 1; next }
  { if (odd) { n++; f[n] = $0; sub(/::h[0-9a-f]+$/, "", f[n]) } odd = !odd }
  END {
    flush()
    printf "%d samples (400,000 instructions each)\n\nby innermost function:\n", total
    for (k in inner) printf "%6.1f%%  %s\n", 100 * inner[k] / total, k | "sort -rn | head -15"
    close("sort -rn | head -15")
    printf "\nby the core function the forward pass calls:\n"
    for (k in outer) printf "%6.1f%%  %s\n", 100 * outer[k] / total, k | "sort -rn | head -12"
  }' "$tmp/sym.txt"
