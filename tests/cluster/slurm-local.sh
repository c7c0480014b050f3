#!/usr/bin/env bash
# A single-node Slurm on this machine, for the test of the Slurm recipe
# (tests/tests/cluster_engines.rs) or to try pipelines/cluster/slurm.sh by hand:
#   tests/cluster/slurm-local.sh start DIR PORT    # then: export SLURM_CONF=DIR/slurm.conf
#   tests/cluster/slurm-local.sh stop DIR
# `start` writes DIR/slurm.conf and a fresh munge key, and starts munged, slurmctld and slurmd
# (as root: slurmd must be root to start jobs as their users), each with its socket, pid file,
# state and log in DIR, slurmctld on 127.0.0.1:PORT and slurmd on PORT+1; it returns once the
# node is idle. Nothing of the system's own Slurm or munge (/etc/slurm, /etc/munge, /run) is
# used or changed. `stop` stops the three by their pid files.
#
# The node declares 16 CPUs and 64 GiB whatever the machine has (SlurmdParameters=
# config_overrides keeps slurmd from draining it for that): the recipe's jobs ask for 4 CPUs
# per shard and 16 for the finish job, and the test submits them as written; nothing is
# enforced (no cgroups in a container: task/none, proctrack/linuxproc), so they share the
# machine's cores.
set -euo pipefail
cmd=${1:?usage: slurm-local.sh start DIR PORT | stop DIR}
dir=${2:?usage: slurm-local.sh start DIR PORT | stop DIR}
mkdir -p "$dir"
dir=$(cd "$dir" && pwd)
stop() {
  for d in slurmd slurmctld munged; do
    [ -f "$dir/$d.pid" ] && kill "$(cat "$dir/$d.pid")" 2>/dev/null || true
  done
}
if [ "$cmd" = stop ]; then
  stop
  exit 0
fi
port=${3:?usage: slurm-local.sh start DIR PORT}
# Debian installs munged and the Slurm daemons in /usr/sbin, which a user's PATH may lack.
export PATH=$PATH:/usr/sbin:/sbin
for b in munged mungekey slurmctld slurmd sinfo; do
  command -v "$b" >/dev/null || { echo "slurm-local: $b is not installed (pipelines/setup-cluster.sh)" >&2; exit 3; }
done
[ "$(id -u)" -eq 0 ] || { echo "slurm-local: slurmd must run as root" >&2; exit 3; }
host=$(hostname -s)
mkdir -p "$dir/state" "$dir/spool"
# munged refuses a key or socket directory that others may write to, or may not enter.
chmod 755 "$dir"
[ -f "$dir/munge.key" ] || mungekey --create --keyfile="$dir/munge.key"
munged --key-file="$dir/munge.key" --socket="$dir/munge.socket" --pid-file="$dir/munged.pid" \
  --log-file="$dir/munged.log" --seed-file="$dir/munged.seed"
cat > "$dir/slurm.conf" <<CONF
ClusterName=rhp-local
SlurmctldHost=$host(127.0.0.1)
SlurmctldPort=$port
SlurmdPort=$((port + 1))
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
# A requeued job may start again only once the credential of its first start has expired
# (2 minutes by default): 5 s, the least allowed, keeps the requeue test short.
AuthInfo=socket=$dir/munge.socket,cred_expire=5
CredType=cred/munge
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/slurmctld.log
SlurmdLogFile=$dir/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
MpiDefault=none
SwitchType=switch/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
SlurmdParameters=config_overrides
# Completed jobs stay visible (scontrol show job) for the test's checks.
MinJobAge=600
KillWait=2
NodeName=$host NodeAddr=127.0.0.1 CPUs=16 RealMemory=65536 State=UNKNOWN
PartitionName=local Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF
export SLURM_CONF=$dir/slurm.conf
slurmctld -f "$SLURM_CONF"
slurmd -f "$SLURM_CONF"
for _ in $(seq 1 300); do
  if sinfo -h -o %T 2>/dev/null | grep -qx idle; then
    exit 0
  fi
  sleep 0.1
done
echo "slurm-local: the node is not idle after 30 s: $(sinfo -h -o '%T %E' 2>&1)" >&2
tail -5 "$dir/slurmctld.log" "$dir/slurmd.log" >&2 || true
stop
exit 1
