"""Snakemake's command line with the SLURM executor plugin's job-state polls at most POLL_S seconds apart.

The plugin (2.8.0) polls first after ``slurm-init-seconds-before-status-checks`` and then adds 10 s to the wait
after every poll in which no job finished (up to 180 s), so on the one-node test cluster a build of short jobs
spends about half its time waiting for the next poll (measured: a 10 s job noticed after 33 s). tests/test_cluster.py
runs its builds through this script so that a job is noticed within POLL_S seconds of its end; nothing else about
the build changes (the same profile, plugin, submissions, retries and states). Run like ``snakemake``:
``python tests/cluster/snakemake_quick_polls.py --profile ...``.
"""

from __future__ import annotations

import sys

from snakemake_interface_executor_plugins.executors.remote import RemoteExecutor

POLL_S = 1  # seconds: the longest wait between two status polls (one squeue call each: nothing on a one-node cluster)

_wait = RemoteExecutor.next_seconds_between_status_checks
RemoteExecutor.next_seconds_between_status_checks = property(_wait.fget, lambda executor, seconds: _wait.fset(executor, min(seconds, POLL_S)))

if __name__ == "__main__":
    from snakemake.cli import main

    sys.exit(main())
