#!/usr/bin/env bash
# A single-node Slurm on this machine, for testing the job arrays of
# `cawm-train replicate --emit slurm` (scripts/slurm-grid-test.sh). Needs Debian's slurm-wlm
# and munge (apt-get install -y slurm-wlm munge) and root (slurmd runs the jobs as their user).
#
#   scripts/slurm-local.sh start    write the config, start munged, slurmctld and slurmd, and
#                                   wait until `sinfo` shows the node idle
#   scripts/slurm-local.sh stop     stop the three daemons
#   scripts/slurm-local.sh status   sinfo and squeue
#
# Everything lives in $CAWM_SLURM_DIR (default /tmp/cawm-slurm): slurm.conf, a private munge
# key and socket, state, spool and logs. Nothing in /etc is changed. Clients find the cluster
# with `export SLURM_CONF=$CAWM_SLURM_DIR/slurm.conf` (start prints it). Source this file to
# get the functions slurm_local_start, slurm_local_stop, slurm_local_status.
set -euo pipefail

CAWM_SLURM_DIR="${CAWM_SLURM_DIR:-/tmp/cawm-slurm}"

slurm_local_start() {
    local d="$CAWM_SLURM_DIR"
    for tool in munged slurmctld slurmd sinfo; do
        command -v "$tool" >/dev/null || {
            echo "slurm-local: $tool not found (apt-get install -y slurm-wlm munge)" >&2
            return 1
        }
    done
    mkdir -p "$d"/munge "$d"/state "$d"/spool
    chmod 700 "$d"/munge
    # A private munge key and socket: the daemons and the clients of this cluster share them.
    if [ ! -s "$d/munge/munge.key" ]; then
        dd if=/dev/urandom of="$d/munge/munge.key" bs=1024 count=1 status=none
    fi
    chmod 400 "$d/munge/munge.key"
    if ! pgrep -F "$d/munge/munged.pid" >/dev/null 2>&1; then
        munged --force --key-file="$d/munge/munge.key" --socket="$d/munge/munge.socket" \
            --pid-file="$d/munge/munged.pid" --log-file="$d/munge/munged.log" \
            --seed-file="$d/munge/munged.seed"
    fi
    # This host as slurmd sees it (CPUs, sockets, cores, threads, memory), reached on loopback.
    local host node
    host="$(hostname -s)"
    node="$(slurmd -C | head -n 1)"
    cat >"$d/slurm.conf" <<CONF
# Written by scripts/slurm-local.sh: one node, this host.
ClusterName=cawm-local
SlurmctldHost=$host(127.0.0.1)
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$d/munge/munge.socket
MpiDefault=none
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
SlurmctldPidFile=$d/slurmctld.pid
SlurmdPidFile=$d/slurmd.pid
SlurmctldLogFile=$d/slurmctld.log
SlurmdLogFile=$d/slurmd.log
StateSaveLocation=$d/state
SlurmdSpoolDir=$d/spool
$node NodeAddr=127.0.0.1 State=UNKNOWN
PartitionName=local Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF
    export SLURM_CONF="$d/slurm.conf"
    if ! pgrep -F "$d/slurmctld.pid" >/dev/null 2>&1; then
        slurmctld -f "$SLURM_CONF"
    fi
    if ! pgrep -F "$d/slurmd.pid" >/dev/null 2>&1; then
        slurmd -f "$SLURM_CONF"
    fi
    local i state=""
    for i in $(seq 1 60); do
        state="$(sinfo -h -n "$host" -o %T 2>/dev/null || true)"
        [ "$state" = idle ] && break
        sleep 1
    done
    if [ "$state" != idle ]; then
        echo "slurm-local: node $host is '${state:-unreachable}' after 60 s; logs in $d" >&2
        tail -n 5 "$d/slurmctld.log" "$d/slurmd.log" >&2 || true
        return 1
    fi
    echo "slurm-local: node $host idle ($node)"
    echo "export SLURM_CONF=$SLURM_CONF"
}

slurm_local_stop() {
    local d="$CAWM_SLURM_DIR" f pid
    for f in "$d/slurmd.pid" "$d/slurmctld.pid" "$d/munge/munged.pid"; do
        if [ -s "$f" ] && pid="$(cat "$f")" && kill -0 "$pid" 2>/dev/null; then
            kill "$pid"
            for _ in $(seq 1 20); do kill -0 "$pid" 2>/dev/null || break; sleep 0.5; done
        fi
        rm -f "$f"
    done
    echo "slurm-local: stopped"
}

slurm_local_status() {
    export SLURM_CONF="$CAWM_SLURM_DIR/slurm.conf"
    sinfo
    squeue
}

if [ "${BASH_SOURCE[0]}" = "$0" ]; then
    case "${1:-}" in
        start) slurm_local_start ;;
        stop) slurm_local_stop ;;
        status) slurm_local_status ;;
        *) echo "usage: $0 start|stop|status" >&2; exit 2 ;;
    esac
fi
