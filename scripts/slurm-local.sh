#!/usr/bin/env bash
# A single-node Slurm cluster on this machine, for testing `cop-train sweep --slurm`
# (trainer/tests/sweep_slurm.rs, docs/SWEEP.md). Debian/Ubuntu, as root, no systemd needed:
#
#   scripts/slurm-local.sh          # install (apt: slurm-wlm, munge), configure, start, wait
#   scripts/slurm-local.sh --stop   # stop the daemons this script started (by their pid files;
#                                   # munged only if this script started it)
#
# What it does: installs slurm-wlm and munge from the distribution if slurmctld is missing;
# writes /etc/slurm/slurm.conf for one node (this host, at 127.0.0.1, with this machine's CPUs
# and 90% of its memory) in one partition `local`: slurmctld and slurmd on localhost, processes
# tracked by proctrack/linuxproc (no cgroups), no accounting, state under /var/spool/slurm-local;
# starts munged, slurmctld and slurmd directly (daemons, pid files in /run); waits until `sinfo`
# shows the node idle. Safe to run again: a running cluster is left as it is (the config is
# rewritten only while the daemons are stopped).
set -euo pipefail

SPOOL=/var/spool/slurm-local
LOGS=/var/log/slurm-local
CTLD_PID=/run/slurm-local-slurmctld.pid
SLURMD_PID=/run/slurm-local-slurmd.pid
MUNGE_PID=/run/munge/munged.pid
TIMEOUT=${SLURM_LOCAL_TIMEOUT:-120}

say() { echo "slurm-local: $*"; }

MUNGE_MARK=/run/slurm-local-started-munged

stop() {
  local files=("$SLURMD_PID" "$CTLD_PID")
  # munged only if this script started it.
  [ -e "$MUNGE_MARK" ] && files+=("$MUNGE_PID")
  for f in "${files[@]}"; do
    if [ -s "$f" ] && kill -0 "$(cat "$f")" 2>/dev/null; then
      say "stopping pid $(cat "$f") ($f)"
      kill "$(cat "$f")" || true
    fi
    rm -f "$f"
  done
  rm -f "$MUNGE_MARK"
}

if [ "${1:-}" = "--stop" ]; then
  stop
  exit 0
fi
if [ "$(id -u)" != 0 ]; then
  say "needs root (apt-get, /etc/slurm, daemons)" >&2
  exit 1
fi

if ! command -v slurmctld >/dev/null || ! command -v slurmd >/dev/null \
  || ! command -v sbatch >/dev/null || ! command -v munged >/dev/null; then
  say "installing slurm-wlm and munge (apt-get)"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends slurm-wlm munge >/dev/null
fi
say "$(slurmctld -V)"

# munge: a key and the daemon.
if [ ! -s /etc/munge/munge.key ]; then
  say "creating /etc/munge/munge.key"
  if command -v mungekey >/dev/null; then
    mungekey --create --keyfile=/etc/munge/munge.key
  else
    dd if=/dev/urandom bs=1 count=1024 of=/etc/munge/munge.key status=none
  fi
fi
mkdir -p /run/munge /var/lib/munge /var/log/munge
chown -R munge:munge /etc/munge /run/munge /var/lib/munge /var/log/munge
chmod 0700 /etc/munge /var/lib/munge /var/log/munge
chmod 0755 /run/munge
chmod 0400 /etc/munge/munge.key
if ! munge -n </dev/null 2>/dev/null | unmunge >/dev/null 2>&1; then
  say "starting munged"
  runuser -u munge -- /usr/sbin/munged
  touch "$MUNGE_MARK"
  for _ in $(seq 50); do
    munge -n </dev/null 2>/dev/null | unmunge >/dev/null 2>&1 && break
    sleep 0.1
  done
fi
munge -n </dev/null | unmunge >/dev/null || { say "munge does not work" >&2; exit 1; }

running() { [ -s "$1" ] && kill -0 "$(cat "$1")" 2>/dev/null; }

HOST=$(hostname -s)
CPUS=$(nproc)
MEM_MB=$(awk '/MemTotal/ { printf "%d", $2 / 1024 * 0.9 }' /proc/meminfo)
if ! running "$CTLD_PID" && ! running "$SLURMD_PID"; then
  mkdir -p /etc/slurm "$SPOOL/ctld" "$SPOOL/d" "$LOGS"
  cat >/etc/slurm/slurm.conf <<EOF
# Written by scripts/slurm-local.sh: a single-node test cluster (this host only).
ClusterName=local
SlurmctldHost=$HOST(127.0.0.1)
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
MpiDefault=none
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
ReturnToService=2
StateSaveLocation=$SPOOL/ctld
SlurmdSpoolDir=$SPOOL/d
SlurmctldPidFile=$CTLD_PID
SlurmdPidFile=$SLURMD_PID
SlurmctldLogFile=$LOGS/slurmctld.log
SlurmdLogFile=$LOGS/slurmd.log
SlurmctldPort=6817
SlurmdPort=6818
SlurmdTimeout=300
InactiveLimit=0
MinJobAge=300
KillWait=30
Waittime=0
NodeName=$HOST NodeAddr=127.0.0.1 CPUs=$CPUS RealMemory=$MEM_MB State=UNKNOWN
PartitionName=local Nodes=$HOST Default=YES MaxTime=INFINITE State=UP
EOF
  say "wrote /etc/slurm/slurm.conf (node $HOST, $CPUS CPUs, $MEM_MB MB, partition local)"
fi
if ! running "$CTLD_PID"; then
  say "starting slurmctld"
  slurmctld
fi
if ! running "$SLURMD_PID"; then
  say "starting slurmd"
  slurmd
fi

say "waiting for the node to be idle (up to ${TIMEOUT}s)"
state=""
for _ in $(seq "$TIMEOUT"); do
  state=$(sinfo -h -n "$HOST" -o %t 2>/dev/null | head -n1 || true)
  case "$state" in
    idle|mix|alloc) break ;;
    down*|drain*|drng*)
      scontrol update NodeName="$HOST" State=RESUME 2>/dev/null || true ;;
  esac
  sleep 1
done
sinfo
case "$state" in
  idle|mix|alloc) say "cluster up: node $HOST is $state" ;;
  *)
    say "the node did not come up (state '$state'); logs:" >&2
    tail -n 20 "$LOGS/slurmctld.log" "$LOGS/slurmd.log" >&2 || true
    exit 1 ;;
esac
