#!/usr/bin/env bash
# Turns this machine (Debian 12, root, no systemd) into a one-node Slurm cluster,
# so the tests can submit real job arrays and dependencies with sbatch.
# Idempotent: when the node already answers, it only prints the summary line.
set -euo pipefail

CONF=/etc/slurm/slurm.conf
LOGS=/var/log/slurm

summary() {
    # Several lines if misconfigured; the first node is the one we made.
    read -r node cpus < <(sinfo -h -N -o '%N %c' | head -n1)
    echo "slurm: single-node cluster up ($node, $cpus cpus)"
}

# Any state but zombie: PID 1 here reaps exited daemons only after a while.
running() { pgrep -x -r R,S,D,T "$1" >/dev/null; }
# A node that runs jobs is as usable as an idle one.
node_up() { sinfo -h -o %t 2>/dev/null | grep -qxE 'idle|mix|alloc'; }

# Daemons first: sinfo takes about 9 s to give up on a controller that is not there.
if running slurmctld && running slurmd && node_up; then
    summary
    exit 0
fi

if ! command -v sbatch >/dev/null 2>&1 || ! command -v slurmctld >/dev/null 2>&1 \
    || ! command -v munged >/dev/null 2>&1; then
    export DEBIAN_FRONTEND=noninteractive
    # Only refresh the index when it does not know the packages yet.
    if ! apt-cache show slurm-wlm munge >/dev/null 2>&1; then
        apt-get update -qq
    fi
    apt-get install -y -qq --no-install-recommends slurm-wlm munge >/dev/null
fi

# munged refuses keys and directories that others can read or write.
install -d -o munge -g munge -m 0700 /etc/munge /var/lib/munge /var/log/munge
install -d -o munge -g munge -m 0755 /run/munge
if [ ! -s /etc/munge/munge.key ]; then
    mungekey --create --keyfile=/etc/munge/munge.key
fi
chown munge:munge /etc/munge/munge.key
chmod 0400 /etc/munge/munge.key
if ! munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then
    # As the munge user: as root, munged refuses the munge-owned log and state files.
    # A fixed origin: no warning when the host name does not resolve.
    runuser -u munge -- /usr/sbin/munged --origin=127.0.0.1
fi

# Named after the host when that name resolves, otherwise localhost, which
# slurmctld accepts as its own name; all traffic goes over 127.0.0.1 either way.
NODE=$(hostname -s)
getent hosts "$NODE" >/dev/null || NODE=localhost

# The hardware as slurmd sees it, so the node is never drained for "low" CPUs or memory.
HW=$(slurmd -C | head -n1)
CPUS=$(sed -n 's/.* CPUs=\([0-9]*\).*/\1/p' <<<"$HW")
[ -n "$CPUS" ] || { echo "start-slurm: cannot read the hardware from 'slurmd -C': $HW" >&2; exit 1; }

install -d -m 0755 /etc/slurm /var/spool/slurmctld /var/spool/slurmd "$LOGS" /run/slurm
cat >"$CONF" <<EOF
# Written by .ci/start-slurm.sh: one node, everything on localhost, no cgroups.
ClusterName=ci
SlurmctldHost=$NODE(127.0.0.1)
# Daemons as root: no slurm user, no ownership of the state directories to fix.
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=/var/spool/slurmctld
SlurmdSpoolDir=/var/spool/slurmd
SlurmctldPidFile=/run/slurm/slurmctld.pid
SlurmdPidFile=/run/slurm/slurmd.pid
SlurmctldLogFile=$LOGS/slurmctld.log
SlurmdLogFile=$LOGS/slurmd.log
# cgroup-free: nothing here needs cgroups (v1 or v2), dbus or systemd.
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
MpiDefault=none
MailProg=/bin/true
# Per CPU, not per core: each 1-CPU array task gets one hardware thread, and
# memory is not a consumable, so tasks without --mem do not each claim the node.
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
SchedulerType=sched/backfill
# A node left DOWN by an earlier run comes back when its slurmd registers.
ReturnToService=2
SlurmdTimeout=300
NodeName=$NODE NodeAddr=127.0.0.1 ${HW#NodeName=* } State=UNKNOWN
PartitionName=debug Nodes=$NODE Default=YES MaxTime=INFINITE State=UP
EOF
# slurmd 22.05 loads a cgroup plugin even with the plugins above. Autodetect
# then fails without a v1 layout (no /sys/fs/cgroup/systemd; on cgroup2 it wants
# dbus and systemd, and refuses hybrid hosts); the v1 plugin touches nothing
# until a cgroup plugin is used, so it starts on any host.
echo 'CgroupPlugin=cgroup/v1' >/etc/slurm/cgroup.conf

# Daemons left from an earlier, broken start would keep the old configuration.
pkill -x slurmd 2>/dev/null || true
pkill -x slurmctld 2>/dev/null || true
for _ in $(seq 20); do running slurmctld || running slurmd || break; sleep 0.5; done

# Both daemonize by default; -N: slurmd would otherwise look for a node named after the host.
# A failure here (bad configuration, port in use) is reported below, with the logs.
slurmctld || true
slurmd -N "$NODE" || true

for _ in $(seq 60); do
    node_up && { summary; exit 0; }
    # A daemon that died will not come back: report at once instead of after 60 s.
    { running slurmctld && running slurmd; } || break
    # A node drained by an earlier run's failure stays so until resumed.
    if sinfo -h -o %t 2>/dev/null | grep -qE '^drain'; then
        scontrol update NodeName="$NODE" State=RESUME || true
    fi
    sleep 1
done

echo "start-slurm: node $NODE is not idle (state: $(sinfo -h -o %t 2>&1 || true);" \
    "running: $(ps -C slurmctld,slurmd,munged -o comm= | xargs echo))" >&2
for log in "$LOGS/slurmctld.log" "$LOGS/slurmd.log" /var/log/munge/munged.log; do
    echo "--- tail of $log" >&2
    tail -n 30 "$log" >&2 2>/dev/null || true
done
exit 1
