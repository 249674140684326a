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
jobs: 200
keep-going: true
retries: 1
rerun-incomplete: true
latency-wait: 60
printshellcmds: true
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
