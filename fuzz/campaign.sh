#!/usr/bin/env bash
# A long fuzzing campaign: every target in fuzz/fuzz_targets for SECONDS each, JOBS
# targets at a time, with a corpus that is kept between campaigns.
#
#   fuzz/campaign.sh [SECONDS [JOBS [TARGET...]]]      (default: 600 s, 2 jobs, all targets)
#
# The working corpus of a target is fuzz/campaign/corpus/TARGET (git-ignored; kept from one
# campaign to the next); the tracked seeds in fuzz/corpus/TARGET are read as a second corpus
# directory, so new inputs never land among the seeds. Crashes go to
# fuzz/campaign/artifacts/TARGET/ (crash-*, oom-*, leak-*, and timeout-* for an input
# slower than TIMEOUT seconds, default 120: generous, because a shared machine under
# `nice` can be slow; slow-unit-* files there are libFuzzer's notes, not findings).
# Each target's libFuzzer log is fuzz/campaign/logs/TARGET.log, and
# fuzz/campaign/summary.tsv gets one line per target and run (kept across campaigns):
#
#   finished  target  seconds  executions  exec_per_s  cov  ft  corpus_units  new_artifacts
#
# (cov: code edges covered; ft: libFuzzer's features, edges refined by hit counts and
# comparisons; a target stops at its first crash.) The exit status is non-zero if any
# target left a new artifact. The targets are built
# once, up front (`cargo +nightly fuzz build`), and run as plain binaries, so editing the
# sources while a campaign runs does not rebuild or disturb it. Run it under `nice -n 19`
# on a shared machine.
set -euo pipefail

fuzz_dir=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
cd "$fuzz_dir"

seconds=${1:-600}
jobs=${2:-2}
shift $(($# > 2 ? 2 : $#))
targets=("$@")
if [ ${#targets[@]} -eq 0 ]; then
  for f in fuzz_targets/*.rs; do
    targets+=("$(basename "$f" .rs)")
  done
fi
[[ $seconds =~ ^[0-9]+$ && $jobs =~ ^[1-9][0-9]*$ ]] ||
  { echo "usage: fuzz/campaign.sh [SECONDS [JOBS [TARGET...]]]" >&2; exit 2; }

out=$fuzz_dir/campaign
mkdir -p "$out/logs"
triple=$(rustc -vV | sed -n 's/^host: //p')
bin_dir=$fuzz_dir/target/$triple/release

echo "building the fuzz targets"
cargo +nightly fuzz build

# run_one TARGET: fuzzes TARGET for $seconds and appends its line to summary.tsv.
run_one() {
  local target=$1 corpus=$out/corpus/$1 artifacts=$out/artifacts/$1/ log=$out/logs/$1.log
  mkdir -p "$corpus" "$artifacts" "$fuzz_dir/corpus/$target"
  # Findings only: libFuzzer also leaves slow-unit-* reports there.
  findings() { find "$artifacts" -type f \( -name 'crash-*' -o -name 'timeout-*' -o -name 'oom-*' -o -name 'leak-*' \) | wc -l; }
  local before
  before=$(findings)
  "$bin_dir/$target" -max_total_time="$seconds" -print_final_stats=1 -timeout="${TIMEOUT:-120}" \
    -rss_limit_mb=2048 -artifact_prefix="$artifacts" "$corpus" "$fuzz_dir/corpus/$target" \
    >"$log" 2>&1 || true
  local crashes execs rate cov ft units
  crashes=$(($(findings) - before))
  execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
  rate=$(sed -n 's/^stat::average_exec_per_sec: *//p' "$log" | tail -1)
  # The last status line carries the final coverage: "#N  DONE|pulse|NEW  cov: C ft: F corp: U/..."
  cov=$(grep -oE 'cov: [0-9]+' "$log" | tail -1 | cut -d' ' -f2)
  ft=$(grep -oE 'ft: [0-9]+' "$log" | tail -1 | cut -d' ' -f2)
  units=$(find "$corpus" -type f | wc -l)
  printf '%s\t%s\t%s\t%s\t%s\t%s\t%s\t%s\t%s\n' "$(date -u +%FT%TZ)" "$target" "$seconds" "${execs:-?}" "${rate:-?}" \
    "${cov:-?}" "${ft:-?}" "$units" "$crashes" >>"$out/summary.tsv"
  echo "$(date -u +%H:%M:%S) $target: ${execs:-?} executions, cov ${cov:-?}, ft ${ft:-?}, $units corpus units, $crashes new artifact(s)"
}

[ -f "$out/summary.tsv" ] ||
  printf 'finished\ttarget\tseconds\texecutions\texec_per_s\tcov\tft\tcorpus_units\tnew_artifacts\n' \
    >"$out/summary.tsv"
started=$(date -u +%FT%TZ)
echo "$(date -u +%H:%M:%S) fuzzing ${#targets[@]} target(s) for ${seconds}s each, $jobs at a time"
running=0
for target in "${targets[@]}"; do
  if [ "$running" -ge "$jobs" ]; then
    wait -n
    running=$((running - 1))
  fi
  run_one "$target" &
  running=$((running + 1))
done
wait

crashed=$(awk -F'\t' -v since="$started" 'NR > 1 && $1 >= since && $9 > 0 {print $2}' "$out/summary.tsv")
if [ -n "$crashed" ]; then
  echo "crashes in:" $crashed "(inputs under $out/artifacts/)" >&2
  exit 1
fi
echo "no crashes; summary in $out/summary.tsv"
