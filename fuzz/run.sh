#!/usr/bin/env bash
# Runs fuzz targets without a sanitizer on the stable toolchain (docs/fuzzing.md).
#   fuzz/run.sh SECONDS [RUNS] [TARGET...]   (default: every target)
# Each target runs until RUNS executions (-1: unlimited) or SECONDS, whichever comes
# first, with -rss_limit_mb=512 -timeout=5, from its working corpus fuzz/corpus/TARGET and
# the committed seeds fuzz/seeds/TARGET. Exits non-zero on the first crash, hang or
# out-of-memory (the input is in fuzz/artifacts/TARGET/). FUZZ_TARGET_DIR, if set, is the
# build's target directory (.ci/run builds there beside the test suite).
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:?usage: fuzz/run.sh SECONDS [RUNS] [TARGET...]}
runs=${2:--1}
shift $(( $# >= 2 ? 2 : 1 ))
targets=("$@")
if [[ ${#targets[@]} -eq 0 ]]; then
  mapfile -t targets < <(cargo fuzz list)
fi
for t in "${targets[@]}"; do
  mkdir -p "fuzz/corpus/$t"
  echo "== fuzz $t: ${secs} s, runs ${runs}"
  cargo fuzz run -s none ${FUZZ_TARGET_DIR:+--target-dir "$FUZZ_TARGET_DIR"} "$t" \
    "fuzz/corpus/$t" "fuzz/seeds/$t" -- \
    -rss_limit_mb=512 -timeout=5 -max_total_time="$secs" -runs="$runs" \
    -print_final_stats=1 -close_fd_mask=1
done
