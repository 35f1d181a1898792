#!/bin/bash
# Stops every `imupose run` daemon for 120-250 ms about once a second, until killed: late
# delivery on demand for the daemon tests (docs/testing.md). Usage:
#   tests/support/stall-daemon.sh & cargo test --release --test daemon_hardware matrix; kill %1
#   pgrep -f "imupose run" | xargs -r kill -CONT   # if it was killed while they were stopped
while true; do
  sleep 0.$((RANDOM % 5 + 6))
  pids=$(pgrep -f "imupose run" | tr '\n' ' ')
  [ -z "$pids" ] && continue
  kill -STOP $pids 2>/dev/null
  sleep 0.$((RANDOM % 13 + 12))
  kill -CONT $pids 2>/dev/null
done
