#!/usr/bin/env bash
# Stops the one-node cluster of tests/cluster/start-slurm.sh: the daemons it started ($STATE/started: slurmd,
# slurmctld, slurmdbd, MariaDB, munged; a machine's own MariaDB or munge is left alone), and waits until they are
# gone. Its state (accounting database, logs) stays for the next start; `--purge` also removes the state folder,
# the generated /etc/slurm files and the accounting database (job ids then start again at 1).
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
ours() { grep -qx "$1" "$STATE/started" 2>/dev/null; }
ours slurmd && { stop slurmd; stop slurmstepd; }
for daemon in slurmctld slurmdbd; do ours "$daemon" && stop "$daemon"; done
if [ "${1:-}" = "--purge" ] && ours mariadbd && pgrep -x mariadbd >/dev/null; then
    mariadb -e "DROP DATABASE IF EXISTS slurm_acct_db; DROP USER IF EXISTS 'slurm'@'localhost';" || true
fi
for daemon in mariadbd munged; do ours "$daemon" && stop "$daemon"; done
rm -f "$STATE/started"
if [ "${1:-}" = "--purge" ]; then
    rm -rf "$STATE" /etc/slurm/slurm.conf /etc/slurm/slurmdbd.conf
    echo "stop-slurm: removed $STATE, the generated /etc/slurm files and the accounting database"
fi
