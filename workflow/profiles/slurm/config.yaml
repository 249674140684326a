# Snakemake on a SLURM cluster (snakemake-executor-plugin-slurm: pip install -e ".[slurm]"):
#   snakemake --profile workflow/profiles/slurm --configfile config/paper.yaml
# Every rule declares threads (from its config section's num_threads; the job's script uses exactly the
# threads granted), mem_mb (from the frames and Gaussians the job will hold: gsrealblur.memory, times the
# attempt on a retry), runtime (minutes) and,
# for the GPU stages (train_3dgs, refine_bpr, render, pose_benchmark, train_deblur, evaluate), gpu=1, or 0
# when the stage's config section says device: cpu (train_deblur: gpu=train_deblur.processes, one GPU per DDP
# process on one node); the partition below stays gpu for them: set it to a CPU partition for a CPU-only config;
# the partitions below are examples: set them (and slurm_account) to your cluster's names.
executor: slurm
# Job states from squeue, not sacct: the plugin (2.4.0 to 2.8.0, pinned in pyproject.toml) compares sacct's State
# field whole, and sacct writes a scancel'd job as "CANCELLED by <uid>", so the build waited for ever on a job
# cancelled by hand (found by tests/test_cluster.py); squeue writes "CANCELLED" and the job is retried. squeue sees
# a finished job for the cluster's MinJobAge (default 300 s), longer than the plugin's longest poll interval (180 s);
# with a MinJobAge under 120 s the plugin goes back to sacct by itself.
slurm-status-command: squeue
jobs: 200
keep-going: true
retries: 1
rerun-incomplete: true
latency-wait: 60
printshellcmds: true
# a failed job's rule log is printed in the build's output (on a cluster the job's stderr is in its SLURM log)
show-failed-logs: true
default-resources:
  slurm_partition: cpu
  mem_mb: 4000
  runtime: 60
set-resources:
  train_3dgs:
    slurm_partition: gpu
  refine_bpr:
    slurm_partition: gpu
  render:
    slurm_partition: gpu
  pose_benchmark:
    slurm_partition: gpu
  train_deblur:
    slurm_partition: gpu
  evaluate:
    slurm_partition: gpu
