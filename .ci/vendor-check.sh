#!/usr/bin/env bash
# Vendor conformance: the vendor's own 3-Space host library (threespace 2.0.2.3, Python 2.7)
# must accept `imupose emulate`, wired and as a dongle with three wireless sensors.
# Prints each check's JSON line; exits non-zero if any check fails.
#   .ci/vendor-check.sh            (from anywhere; builds imupose in the workspace target/)
#   IMUPOSE_PROFILE=debug .ci/vendor-check.sh
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
check=${VENDOR_CLIENT_CHECK:-$root/../shared/tools/vendor-client-check}
if [[ ! -x $check ]]; then
  echo "vendor-check: $check not found (shared/ must sit beside the checkout)" >&2
  exit 2
fi
cd "$root"
# Release by default: .ci/run has just built the workspace in release, so this is cheap there.
# IMUPOSE_PROFILE=debug uses a debug build (`cargo build -p imupose`) instead.
profile=${IMUPOSE_PROFILE:-release}
case $profile in
  release) cargo build -q --release -p imupose ;;
  debug) cargo build -q -p imupose ;;
  *) echo "vendor-check: IMUPOSE_PROFILE must be release or debug" >&2; exit 2 ;;
esac
bin=$(cargo metadata --format-version 1 --no-deps 2>/dev/null | python3 -c 'import json,sys; print(json.load(sys.stdin)["target_directory"])')/$profile/imupose
tmp=$(mktemp -d)
emu_pid=""
cleanup() {
  if [[ -n $emu_pid ]] && kill -0 "$emu_pid" 2>/dev/null; then kill "$emu_pid" 2>/dev/null || true; wait "$emu_pid" 2>/dev/null || true; fi
  rm -rf "$tmp"
}
trap cleanup EXIT

# Starts the emulator with the given arguments on $tmp/$1 and waits for it to print the link.
start_emulator() {
  local link=$tmp/$1; shift
  "$bin" emulate --link "$link" "$@" >"$tmp/emu.out" 2>"$tmp/emu.err" &
  emu_pid=$!
  for _ in $(seq 1 100); do
    if grep -qxF "$link" "$tmp/emu.out" 2>/dev/null; then return 0; fi
    if ! kill -0 "$emu_pid" 2>/dev/null; then break; fi
    sleep 0.05
  done
  echo "vendor-check: emulator did not become ready: $(cat "$tmp/emu.err")" >&2
  return 1
}

stop_emulator() {
  kill "$emu_pid" 2>/dev/null || true
  wait "$emu_pid" 2>/dev/null || true
  emu_pid=""
}

status=0
# A recording with irregular rows at ~200 Hz (4.5-5.5 ms steps), so that `--timestamps
# sample` (one frame per row, stamped with the row's own time) streams near the 200 Hz the
# harness counts on (it wants >= 70 % of 200 frames/s).
python3 - "$tmp/rec200.csv" <<'PY'
import math, random, sys
random.seed(8)
with open(sys.argv[1], "w") as f:
    f.write("time_s,sensor,gyro_x,gyro_y,gyro_z,accel_x,accel_y,accel_z\n")
    t = 0.0
    while t < 12.0:
        t += 0.0045 + 0.001 * random.random()
        for s in ("tibia", "thigh", "back"):
            f.write("%.6f,%s,%.6f,0.01,0,%.5f,0,%.5f\n" % (t, s, 0.3 * math.sin(t), 9.80665 * math.cos(0.1 * t), 9.80665 * math.sin(0.1 * t)))
PY
# The emulator's timing modes (docs/sensor-timing.md), each checked wired and as a dongle:
# loss, jitter, bursts and drift must not upset the vendor library either. A clock reset
# (--clock-reset) is left out here: its timestamps go back by design, which the harness's
# "stream_timestamps_increasing" check flags whenever the reset lands inside its 1 s
# streaming window (a race, not a protocol fault); our own driver's handling of it is
# tested in tests/emulator_e2e.rs and the daemon matrix.
modes=(
  ""
  "--timestamps sample --recording $tmp/rec200.csv"
  "--timestamps sample --recording $tmp/rec200.csv --burst 4 --jitter-ms 3 --drop-rate 0.02"
  "--timestamps grid --clock-drift-ppm 100"
)
for mode in "${modes[@]}"; do
  # shellcheck disable=SC2086
  start_emulator usb $mode
  if out=$("$check" usb "$tmp/usb" 2>"$tmp/check.err"); then echo "$out"; else status=1; echo "$out"; echo "vendor-check: usb [$mode] FAILED: $(tail -5 "$tmp/check.err")" >&2; fi
  stop_emulator
  if [[ -e $tmp/usb ]]; then echo "vendor-check: the emulator left its link behind" >&2; status=1; fi

  # shellcheck disable=SC2086
  start_emulator dongle --dongle --sensors tibia,thigh,back $mode
  if out=$("$check" dongle "$tmp/dongle" 0,1,2 2>"$tmp/check.err"); then echo "$out"; else status=1; echo "$out"; echo "vendor-check: dongle [$mode] FAILED: $(tail -5 "$tmp/check.err")" >&2; fi
  stop_emulator
  echo "vendor-check: mode [${mode:-default}] done" >&2
done

if [[ $status -eq 0 ]]; then echo "vendor-check: ok (usb, dongle 0,1,2; ${#modes[@]} timing modes)" >&2; fi
exit $status
