#!/bin/bash
# Stops every `imupose run` daemon for 120-250 ms about once a second, until killed.
while true; do
  sleep 0.$((RANDOM % 5 + 6))
  pids=$(pgrep -f "imupose run" | tr '\n' ' ')
  [ -z "$pids" ] && continue
  kill -STOP $pids 2>/dev/null
  sleep 0.$((RANDOM % 13 + 12))
  kill -CONT $pids 2>/dev/null
done
