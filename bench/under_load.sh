#!/usr/bin/env bash
# Run a command with N CPU hogs beside it (a loaded machine), then stop the hogs.
#
#   bench/under_load.sh [-n N] [--] COMMAND [ARGS...]
#
#   -n N   busy loops to run (default 3: on a 2-core machine, more runnable work than
#          cores, as with cameras, a recorder and RViz beside the calibration)
#
# Each hog is a shell busy loop (one process); they start before the
# command and are stopped by pid when it ends, fails, or this script is interrupted
# (Ctrl-C, SIGTERM, SIGHUP: the command gets SIGTERM): none is left behind. Prints the hog count, the load average
# before and after, the command's wall time, and exits with the command's status.
#
# Examples:
#   bench/under_load.sh ./run calibrate
#   bench/under_load.sh -n 3 ./run test -q -x -p no:cacheprovider
set -Eeuo pipefail

hogs=3
while (($#)); do
  case "$1" in
    -n)
      [[ $# -ge 2 && "$2" =~ ^[0-9]+$ ]] || {
        echo "under_load: -n needs a count, got '${2:-}'" >&2
        exit 2
      }
      hogs="$2"
      shift 2
      ;;
    --)
      shift
      break
      ;;
    -h | --help)
      sed -n '2,15s/^# \{0,1\}//p' "${BASH_SOURCE[0]}" >&2
      exit 0
      ;;
    *) break ;;
  esac
done
(($#)) || {
  echo 'under_load: no command given (usage: bench/under_load.sh [-n N] [--] COMMAND ...)' >&2
  exit 2
}

pids=()
cmd_pid=''
stop_command() {
  [[ -n "$cmd_pid" ]] && kill -TERM "$cmd_pid" 2>/dev/null
  [[ -n "$cmd_pid" ]] && wait "$cmd_pid" 2>/dev/null
  cmd_pid=''
}
stop_hogs() {
  local pid
  for pid in "${pids[@]}"; do
    kill -TERM "$pid" 2>/dev/null || true
  done
  for pid in "${pids[@]}"; do
    wait "$pid" 2>/dev/null || true
  done
  pids=()
}
trap stop_hogs EXIT
trap 'stop_command; stop_hogs; exit 130' INT
trap 'stop_command; stop_hogs; exit 143' TERM HUP

for ((i = 0; i < hogs; i++)); do
  # A shell loop on a builtin: one process, no children, stopped by its pid.
  sh -c 'while :; do :; done' </dev/null >/dev/null 2>&1 &
  pids+=("$!")
done
load_before="$(cut -d' ' -f1-3 /proc/loadavg)"
echo "under_load: $hogs CPU hog(s) running (pids ${pids[*]:-none}); load average $load_before" >&2

start="$(date +%s.%N)"
# In the background and waited for, so that a signal to this script is handled at once
# (bash runs traps only between foreground commands) and passed on to the command.
set +e
"$@" &
cmd_pid=$!
wait "$cmd_pid"
rc=$?
cmd_pid=''
set -e
end="$(date +%s.%N)"
stop_hogs
awk -v a="$start" -v b="$end" -v n="$hogs" -v rc="$rc" -v l0="$load_before" \
  -v l1="$(cut -d' ' -f1-3 /proc/loadavg)" \
  'BEGIN { printf "under_load: command exited %d after %.1f s with %d hog(s) (load average %s -> %s)\n", rc, b - a, n, l0, l1 }' >&2
exit "$rc"
