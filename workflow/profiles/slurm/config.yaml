# Snakemake profile for a SLURM cluster (Snakemake's own SLURM executor, `pip install physface[slurm]`):
#   snakemake --workflow-profile workflow/profiles/slurm --jobs 50
# Every rule declares its threads and its resources (mem_mb, runtime in minutes and, with `device: cuda` in the
# config, gpu=1 on the learned stages); the executor turns them into each job's sbatch request (--cpus-per-task,
# --mem, --time, the GPU). Site settings are added here or on the command line, e.g.
#   --default-resources slurm_partition=gpu slurm_account=myproject
executor: slurm
jobs: 50
latency-wait: 60           # shared file systems show a finished job's outputs late
retries: 1                 # one retry of a failed job (a preempted node, a transient file system error)
rerun-incomplete: true
printshellcmds: true
default-resources:
  mem_mb: 2000
  runtime: 30
