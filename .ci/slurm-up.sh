#!/usr/bin/env bash
# A one-node Slurm cluster on this machine, for tests/study_slurm.rs: Debian's slurm-wlm and
# munge (installed only where missing), munged, slurmctld and slurmd with a generated
# slurm.conf whose state lives under a temporary directory. Meant for a CI container run as
# root (SlurmUser=root; no cgroups: proctrack/linuxproc, task/none).
#
# Prints `export SLURM_CONF=…` for the caller to eval (a second call reuses the running
# cluster); `sbatch`, `squeue`, `scontrol` and
# `scancel` then reach the cluster. Stops with an error when the node is not idle in 60 s.
set -euo pipefail
if ! command -v slurmctld >/dev/null 2>&1 || ! command -v munged >/dev/null 2>&1; then
  apt-get update -qq >&2
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq slurm-wlm munge >&2
fi
# A fixed place by default, so that a second call finds the cluster of the first.
state="${CHARGRAN_SLURM_DIR:-/tmp/chargran-slurm}"
mkdir -p "$state"/{munge,spool/ctld,spool/d,log,run}
chmod 700 "$state/munge"
# munge: a key of its own and a socket under the state directory (no system service).
key="$state/munge/munge.key"
[ -f "$key" ] || dd if=/dev/urandom bs=1 count=1024 of="$key" status=none
chmod 400 "$key"
socket="$state/munge/munge.socket"
if ! munge -n -S "$socket" >/dev/null 2>&1; then
  munged --force --key-file="$key" --socket="$socket" \
    --pid-file="$state/munge/munged.pid" --log-file="$state/log/munged.log" \
    --seed-file="$state/munge/munged.seed"
fi
host="$(hostname -s)"
cpus="$(nproc)"
# Memory: what slurmd will report, less a margin (a node that reports less than its
# RealMemory is drained).
mem_mb="$(( $(awk '/MemTotal/ {print $2}' /proc/meminfo) / 1024 * 9 / 10 ))"
conf="$state/slurm.conf"
cat >"$conf" <<CONF
ClusterName=chargran-ci
SlurmctldHost=$host
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$socket
MpiDefault=none
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
StateSaveLocation=$state/spool/ctld
SlurmdSpoolDir=$state/spool/d
SlurmctldPidFile=$state/run/slurmctld.pid
SlurmdPidFile=$state/run/slurmd.pid
SlurmctldLogFile=$state/log/slurmctld.log
SlurmdLogFile=$state/log/slurmd.log
SlurmctldPort=6817
SlurmdPort=6818
SchedulerParameters=sched_interval=1
MessageTimeout=30
MinJobAge=300
KillWait=5
NodeName=$host CPUs=$cpus RealMemory=$mem_mb State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP OverSubscribe=NO
CONF
export SLURM_CONF="$conf"
running() { [ -f "$1" ] && kill -0 "$(cat "$1")" 2>/dev/null; }
running "$state/run/slurmctld.pid" || slurmctld -f "$conf"
running "$state/run/slurmd.pid" || slurmd -f "$conf"
for _ in $(seq 1 60); do
  if sinfo -h -o '%T' 2>/dev/null | grep -qx 'idle'; then
    echo "export SLURM_CONF=$conf"
    exit 0
  fi
  sleep 1
done
echo "slurm-up: the node did not come up; see $state/log" >&2
sinfo >&2 || true
tail -20 "$state/log/slurmctld.log" "$state/log/slurmd.log" >&2 || true
exit 1
