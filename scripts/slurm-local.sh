#!/usr/bin/env bash
# A one-node Slurm on this machine, for the cluster back-end's tests and for trying
# `reproduce --slurm` without a cluster (Debian's slurmctld, slurmd, slurm-client and munge;
# Slurm 22.05 on Debian 12). Needs root; installs the packages when missing; no systemd.
#
#   scripts/slurm-local.sh start     # installs if needed, starts munged, slurmctld, slurmd; waits for `idle`
#   scripts/slurm-local.sh stop      # stops the daemons this script started
#   scripts/slurm-local.sh status    # prints the node state, or "down"
#
# State, spool and logs live in $SACMOE_SLURM_DIR (default /tmp/sacmoe-slurm). Exit code 3
# with a line saying why when Slurm cannot run here (not root, no packages), so that callers
# can count their tests as skipped.
set -euo pipefail
dir=${SACMOE_SLURM_DIR:-/tmp/sacmoe-slurm}
conf="$dir/slurm.conf"

cannot() {
    echo "slurm-local: $*" >&2
    exit 3
}

install() {
    command -v slurmctld >/dev/null && command -v slurmd >/dev/null && command -v sbatch >/dev/null &&
        command -v munged >/dev/null && return 0
    [ "$(id -u)" = 0 ] || cannot "Slurm is not installed and installing it needs root"
    command -v apt-get >/dev/null || cannot "Slurm is not installed and this is not a Debian-like system (no apt-get)"
    echo "slurm-local: installing slurmctld slurmd slurm-client munge (one time)" >&2
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q slurmctld slurmd slurm-client munge >/dev/null ||
        { apt-get update -q >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -q slurmctld slurmd slurm-client munge >/dev/null; } ||
        cannot "apt-get could not install Slurm"
}

start_munge() {
    if pgrep -x munged >/dev/null; then return 0; fi
    [ -f /etc/munge/munge.key ] || { /usr/sbin/mungekey --create 2>/dev/null || /usr/sbin/create-munge-key -f; }
    chown munge:munge /etc/munge/munge.key
    chmod 400 /etc/munge/munge.key
    mkdir -p /run/munge /var/log/munge /var/lib/munge
    chown munge:munge /run/munge /var/log/munge /var/lib/munge
    su -s /bin/sh munge -c /usr/sbin/munged
    echo munged >>"$dir/started"
}

write_conf() {
    local host node
    host=$(hostname -s)
    # The node line slurmd detects, with a small RealMemory so that jobs asking for none fit.
    node=$(slurmd -C | head -n 1 | sed -E 's/RealMemory=[0-9]+/RealMemory=1000/')
    mkdir -p "$dir/state" "$dir/spool" "$dir/log"
    cat >"$conf" <<CONF
ClusterName=sacmoe-local
SlurmctldHost=$host
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
AuthInfo=cred_expire=10
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/log/slurmctld.log
SlurmdLogFile=$dir/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/none
MailProg=/bin/true
ReturnToService=2
SchedulerType=sched/backfill
MinJobAge=300
$node State=UNKNOWN
PartitionName=local Nodes=ALL Default=YES MaxTime=INFINITE State=UP
CONF
}

state() {
    SLURM_CONF="$conf" timeout 5 sinfo -h -o %T 2>/dev/null | head -n 1
}

case "${1:-}" in
    start)
        install
        [ "$(id -u)" = 0 ] || cannot "starting slurmctld and slurmd needs root"
        mkdir -p "$dir"
        if [ -n "$(state)" ]; then
            echo "slurm-local: already running ($(state)); SLURM_CONF=$conf"
            exit 0
        fi
        : >"$dir/started"
        start_munge
        write_conf
        SLURM_CONF="$conf" slurmctld && echo slurmctld >>"$dir/started"
        SLURM_CONF="$conf" slurmd && echo slurmd >>"$dir/started"
        for _ in $(seq 60); do
            case "$(state)" in
                idle* | mix* | alloc*) echo "slurm-local: up ($(state)); export SLURM_CONF=$conf"; exit 0 ;;
            esac
            sleep 0.5
        done
        cannot "the node did not come up within 30 s; see $dir/log/"
        ;;
    stop)
        [ -f "$dir/started" ] || exit 0
        for daemon in $(tac "$dir/started"); do
            pkill -x "$daemon" 2>/dev/null || true
        done
        rm -f "$dir/started"
        ;;
    status)
        s=$(state)
        echo "${s:-down}"
        ;;
    *)
        echo "usage: scripts/slurm-local.sh start|stop|status" >&2
        exit 2
        ;;
esac
