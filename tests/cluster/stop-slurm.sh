#!/usr/bin/env bash
# Stops the one-node cluster of tests/cluster/start-slurm.sh: slurmd, slurmctld, slurmdbd, MariaDB and munged,
# each only if running, and waits until they are gone. Its state (accounting database, logs) stays for the next
# start; `--purge` also removes the state folder and the generated /etc/slurm files.
set -euo pipefail
STATE=${GSREALBLUR_SLURM_STATE:-/var/spool/gsrealblur-slurm}
[ "$(id -u)" = 0 ] || { echo "stop-slurm: error: needs root" >&2; exit 1; }

stop() {  # stop NAME: SIGTERM, then wait up to 20 s (SIGKILL after that)
    pgrep -x "$1" >/dev/null 2>&1 || return 0
    pkill -TERM -x "$1" || true
    for _ in $(seq 100); do pgrep -x "$1" >/dev/null 2>&1 || { echo "stop-slurm: $1 stopped"; return 0; }; sleep 0.2; done
    pkill -KILL -x "$1" || true
    echo "stop-slurm: $1 killed (did not stop within 20 s)"
}
stop slurmd
stop slurmstepd
stop slurmctld
stop slurmdbd
stop mariadbd
stop munged
if [ "${1:-}" = "--purge" ]; then
    rm -rf "$STATE" /etc/slurm/slurm.conf /etc/slurm/slurmdbd.conf
    echo "stop-slurm: removed $STATE and the generated /etc/slurm files"
fi
