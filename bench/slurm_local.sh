#!/usr/bin/env bash
# The tiny DAG through Snakemake's SLURM executor on a real single-node SLURM cluster on this machine
# (Debian's slurm-wlm and munge, started here and stopped at the end), with the workflow's SLURM profile.
#
#   sudo bench/slurm_local.sh [work-folder]        (root: it writes /etc/slurm and starts the daemons)
#
# Needs: apt-get install slurm-wlm munge; the project installed in .venv with the [slurm] extra.
# Prints the jobs SLURM ran (sacct is not configured: squeue/scontrol during the run, the job logs after it).
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
WORK=${1:-$(mktemp -d /tmp/physface-slurm.XXXXXX)}
mkdir -p "$WORK"
command -v slurmctld >/dev/null || { echo "slurm_local: slurm-wlm is not installed (apt-get install slurm-wlm munge)"; exit 1; }
[ "$(id -u)" = 0 ] || { echo "slurm_local: run as root (it configures and starts slurmctld, slurmd, munged)"; exit 1; }

CPUS=$(nproc)
MEM=$(( $(awk '/MemTotal/ {print $2}' /proc/meminfo) / 1024 - 2048 ))
HOST=$(hostname -s)
mkdir -p /etc/slurm /var/spool/slurmctld /var/spool/slurmd /var/log/slurm /run/munge /etc/munge
cat > /etc/slurm/slurm.conf <<EOF
ClusterName=physface-local
SlurmctldHost=$HOST
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=/var/spool/slurmctld
SlurmdSpoolDir=/var/spool/slurmd
SlurmctldLogFile=/var/log/slurm/slurmctld.log
SlurmdLogFile=/var/log/slurm/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
# finished jobs stay visible to squeue (the executor's status command here) for an hour
MinJobAge=3600
ReturnToService=2
NodeName=$HOST CPUs=$CPUS RealMemory=$MEM State=UNKNOWN
PartitionName=local Nodes=$HOST Default=YES MaxTime=INFINITE State=UP
EOF
[ -s /etc/munge/munge.key ] || { dd if=/dev/urandom bs=1 count=1024 of=/etc/munge/munge.key 2>/dev/null; }
chown -R munge:munge /etc/munge /run/munge 2>/dev/null || true
chmod 0400 /etc/munge/munge.key

stop() {
  pkill -x slurmd 2>/dev/null || true
  pkill -x slurmctld 2>/dev/null || true
  pkill -x munged 2>/dev/null || true
}
trap stop EXIT
stop
sleep 1
(su -s /bin/sh munge -c /usr/sbin/munged 2>/dev/null || /usr/sbin/munged --force)
slurmctld -i
slurmd
for _ in $(seq 60); do
  sinfo -h -o "%T" 2>/dev/null | grep -q idle && break
  sleep 1
done
sinfo
echo "slurm_local: cluster up ($CPUS CPUs, $MEM MB); the tiny DAG in $WORK"

export OPENBLAS_NUM_THREADS=1 VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow
start=$(date +%s)
"$ROOT/.venv/bin/snakemake" --snakefile "$ROOT/Snakefile" --configfile "$ROOT/tests/e2e/config.yaml" \
  --directory "$WORK" --workflow-profile "$ROOT/workflow/profiles/slurm" --jobs 4 --slurm-no-account \
  --slurm-status-command squeue --slurm-keep-successful-logs --slurm-init-seconds-before-status-checks 5 \
  -- all > "$WORK/snakemake.log" 2>&1 && rc=0 || rc=$?
end=$(date +%s)
echo "slurm_local: snakemake exit $rc after $((end - start)) s"
squeue -h -t all -o "%i %j %T %C %m %l %M" > "$WORK/jobs.txt" 2>/dev/null || true
echo "slurm_local: $(wc -l < "$WORK/jobs.txt") SLURM jobs (id name state cpus memory time-limit run-time):"
sort -k2 "$WORK/jobs.txt" | awk '{print "  " $0}' | head -60
grep -E "^(job|total)|Finished|Error" "$WORK/snakemake.log" | tail -5 || true
exit $rc
