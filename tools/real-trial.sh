#!/usr/bin/env bash
# Replays the one real trial of ../shared/real-data/neura-sparse01 (Sy et al., IEEE TBME
# 2020: quiet standing, a walk with a 180° turn, standing; not in this repository) with
# the known and the nominal placement, and prints the RMS error per angle over its
# windows (docs/estimator.md, "Motion the model does not describe"). A development check,
# not a test: walking is outside the squat method, and the data may not be committed.
#   tools/real-trial.sh [DATA_DIR]     (default ../shared/real-data/neura-sparse01)
set -euo pipefail
cd "$(dirname "$0")/.."
data=${1:-../shared/real-data/neura-sparse01}
c="$data/contract"
[[ -f "$c/recording.csv" ]] || { echo "no $c/recording.csv" >&2; exit 2; }
cargo build --release -q -p imupose
out=$(mktemp -d)
for s in known nominal; do
  echo "== session-$s.toml"
  target/release/imupose replay "$c/recording.csv" --session "$c/session-$s.toml" \
    --out "$out/$s.csv" | grep -E "motion the model|accelerometer bias" || true
  python3 tools/score_windows.py "$c/truth.csv" "$out/$s.csv"
done
rm -rf "$out"
