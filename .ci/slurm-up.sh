#!/usr/bin/env bash
# Starts a single-node Slurm cluster on this machine (for tests/slurm_sweep.rs): installs
# slurm-wlm and munge when missing, writes a munge key and a slurm.conf with one node of this
# machine's CPUs and memory in one partition `debug`, starts munged, slurmctld and slurmd, and
# waits until `sinfo` shows the node idle. Idempotent: daemons already running are kept.
# Needs root. Exits 0 with a message (and no cluster) when that is impossible, so the Slurm
# test then skips with its own printed reason.
set -uo pipefail

log() { echo "slurm-up: $*"; }

if [ "$(id -u)" != 0 ]; then
    log "not root: no local Slurm cluster (tests/slurm_sweep.rs will skip)"
    exit 0
fi
if ! command -v slurmctld >/dev/null 2>&1 || ! command -v munged >/dev/null 2>&1; then
    log "installing slurm-wlm and munge"
    if ! { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq slurm-wlm munge; } >/tmp/slurm-up-apt.log 2>&1; then
        log "apt-get install failed (see /tmp/slurm-up-apt.log): no local Slurm cluster"
        exit 0
    fi
fi

host="$(hostname -s)"
cpus="$(nproc)"
# RealMemory must not exceed what slurmd detects: take 90 % of MemTotal.
mem_mb="$(awk '/^MemTotal:/ { printf "%d", $2 / 1024 * 0.9 }' /proc/meminfo)"

# munge: a key, then the daemon.
mkdir -p /etc/munge /var/log/munge /var/lib/munge /run/munge
if [ ! -s /etc/munge/munge.key ]; then
    dd if=/dev/urandom of=/etc/munge/munge.key bs=1 count=1024 status=none
fi
chown -R munge:munge /etc/munge /var/log/munge /var/lib/munge /run/munge 2>/dev/null || true
chmod 0700 /etc/munge /var/log/munge /var/lib/munge
chmod 0755 /run/munge
chmod 0400 /etc/munge/munge.key
if ! pgrep -x munged >/dev/null; then
    log "starting munged"
    if id munge >/dev/null 2>&1; then
        runuser -u munge -- /usr/sbin/munged || /usr/sbin/munged --force
    else
        /usr/sbin/munged --force
    fi
fi

# slurm.conf (rewritten only when its content changes).
mkdir -p /etc/slurm /var/spool/slurmctld /var/spool/slurmd /var/log/slurm /run/slurm
conf="$(cat <<CONF
# Written by .ci/slurm-up.sh: a single-node cluster for the slamopt tests.
ClusterName=local
SlurmctldHost=${host}
SlurmUser=root
AuthType=auth/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
MpiDefault=none
SchedulerType=sched/backfill
JobCompType=jobcomp/none
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
MinJobAge=600
StateSaveLocation=/var/spool/slurmctld
SlurmdSpoolDir=/var/spool/slurmd
SlurmctldPidFile=/run/slurm/slurmctld.pid
SlurmdPidFile=/run/slurm/slurmd.pid
SlurmctldLogFile=/var/log/slurm/slurmctld.log
SlurmdLogFile=/var/log/slurm/slurmd.log
NodeName=${host} CPUs=${cpus} RealMemory=${mem_mb} State=UNKNOWN
PartitionName=debug Nodes=${host} Default=YES MaxTime=INFINITE State=UP
CONF
)"
restart=0
if [ ! -f /etc/slurm/slurm.conf ] || [ "$(cat /etc/slurm/slurm.conf)" != "$conf" ]; then
    printf '%s\n' "$conf" >/etc/slurm/slurm.conf
    restart=1
fi
if [ "$restart" = 1 ]; then
    for daemon in slurmd slurmctld; do
        if pgrep -x "$daemon" >/dev/null; then
            log "configuration changed: stopping $daemon"
            kill "$(pgrep -x "$daemon")" 2>/dev/null || true
        fi
    done
    sleep 1
fi
if ! pgrep -x slurmctld >/dev/null; then
    log "starting slurmctld"
    /usr/sbin/slurmctld
fi
if ! pgrep -x slurmd >/dev/null; then
    log "starting slurmd"
    /usr/sbin/slurmd
fi

# Wait (up to 60 s) until the node is idle (or mixed/allocated: already running jobs).
for _ in $(seq 1 60); do
    state="$(sinfo -h -n "$host" -o '%T' 2>/dev/null | head -n1)"
    case "$state" in
        idle|mixed|allocated|completing)
            log "node ${host} ${state} (${cpus} CPUs, ${mem_mb} MB)"
            exit 0
            ;;
        down*|drain*)
            scontrol update NodeName="$host" State=RESUME >/dev/null 2>&1 || true
            ;;
    esac
    sleep 1
done
log "node ${host} did not become idle (state '${state:-none}'); see /var/log/slurm/"
exit 0
