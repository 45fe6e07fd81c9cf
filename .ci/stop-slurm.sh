#!/usr/bin/env bash
# Stops the single-node cluster of .ci/start-slurm.sh. Idempotent: a daemon
# that is not running is skipped. State and configuration stay for the next start.
set -euo pipefail
# Any state but zombie: PID 1 here reaps exited daemons only after a while.
running() { pgrep -x -r R,S,D,T "$1" >/dev/null; }
for daemon in slurmd slurmctld munged; do
    pkill -x "$daemon" 2>/dev/null || true
    # Wait, so that a start right after finds the ports and the socket free.
    for _ in $(seq 20); do running "$daemon" || break; sleep 0.5; done
    if running "$daemon"; then
        echo "stop-slurm: $daemon still running after 10 s" >&2
        exit 1
    fi
done
echo "slurm: stopped"
