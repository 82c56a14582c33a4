#!/usr/bin/env bash
# Runs ops/slurm/opg-multinode.sbatch through a real Slurm on this one machine (issue #20):
# installs Debian's slurm-wlm and munge if missing, writes a small cluster's slurm.conf in a
# folder of its own, starts munged, slurmctld and two slurmd (those not already up), submits
# the heterogeneous job with `sbatch`, waits for it, and reads the learner's progress back.
# Exits 0 only if the learner host reached an iteration > 0 and its summary lists remote actors.
#
# Usage: bash scripts/slurm-local.sh [--keep]
#   --keep  leave the Slurm daemons running at the end (by default the ones this script
#           started are stopped; daemons it found running are always left alone)
# Environment: OPG_SLURM_DIR  the cluster's folder: slurm.conf, state, logs
#                             (default ${TMPDIR:-/tmp}/opg-slurm)
#              OPG_DURATION   the actor hosts' training time (default 2m; the learner host
#                             runs OPG_DRAIN, 30 s, longer); other OPG_* as in the sbatch file
# Needs root (daemons, apt-get) and the release binaries (cargo build --release --bins).
set -euo pipefail
cd "$(dirname "$0")/.."
keep=0
case "${1:-}" in
    --keep) keep=1 ;;
    "") ;;
    *) sed -n '2,15p' "$0" | sed 's/^# \{0,1\}//' >&2; exit 2 ;;
esac
say() { echo "slurm-local: $*" >&2; }

for b in opg-launch opg-bridge opg-actor opg-replay opg-learner; do
    [ -x "target/release/$b" ] || { say "target/release/$b is missing: cargo build --release --bins"; exit 1; }
done
if ! command -v slurmctld >/dev/null || ! command -v slurmd >/dev/null ||
    ! command -v sbatch >/dev/null || ! command -v munged >/dev/null; then
    say "installing slurm-wlm and munge"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends slurm-wlm munge >/dev/null
fi

dir=${OPG_SLURM_DIR:-${TMPDIR:-/tmp}/opg-slurm}
mkdir -p "$dir/state" "$dir/spool" "$dir/log"
export SLURM_CONF="$dir/slurm.conf" # every Slurm command, and the job's srun, read this one
host=$(hostname -s)
cpus=$(nproc)
mem=$(($(awk '/^MemTotal:/ { print $2 }' /proc/meminfo) * 9 / 20 / 1024)) # MiB: 90 %, halved
nodes=(opg-0 opg-1)

# Two Slurm nodes on this one machine (two slurmd, each on a port of its own, both reached at
# 127.0.0.1), each with the machine's CPUs: the learner host's component runs on one, the
# actor hosts' on the other. One node will not do: Slurm schedules heterogeneous jobs by
# backfill alone, which plans whole nodes, so a component planned on a node keeps the other
# component off it however many cores are free. Every daemon runs as root, with no cgroup,
# accounting or task plugins (this may be a container, where cgroups cannot be delegated;
# processes are tracked through /proc). Backfill runs every 5 s and starts a het job at once.
conf="ClusterName=opg-local
SlurmctldHost=$host
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool/%n
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd-%n.pid
SlurmctldLogFile=$dir/log/slurmctld.log
SlurmdLogFile=$dir/log/slurmd-%n.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
MpiDefault=none
SchedulerType=sched/backfill
SchedulerParameters=bf_interval=5,bf_hetjob_immediate
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
MinJobAge=3600
NodeName=opg-[0-1] NodeHostname=$host NodeAddr=127.0.0.1 Port=17000-17001 CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=opg Nodes=opg-[0-1] Default=YES MaxTime=INFINITE State=UP"
[ "$(cat "$SLURM_CONF" 2>/dev/null)" = "$conf" ] || printf '%s\n' "$conf" >"$SLURM_CONF"

# A daemon is up if its pid file names a live process (a zombie, unreaped in a container
# whose init does not reap, does not count).
alive() {
    local pid
    pid=$(cat "$1" 2>/dev/null) || return 1
    [ -n "$pid" ] && [ -r "/proc/$pid/stat" ] && ! awk '{ exit $3 != "Z" }' "/proc/$pid/stat"
}
started=() # pid files of the daemons this script started
stop_daemons() {
    ((${#started[@]})) || return 0
    local f names=("${started[@]##*/}")
    if ((keep)); then
        say "left running: ${names[*]%.pid} (SLURM_CONF=$SLURM_CONF; pid files in $dir)"
        return 0
    fi
    for f in "${started[@]}"; do kill "$(cat "$f")" 2>/dev/null || true; done
    say "stopped the daemons it started: ${names[*]%.pid}"
}
trap stop_daemons EXIT

# munge: the key (made once, as the package would) and the daemon, run as its own user.
if [ ! -s /etc/munge/munge.key ]; then
    mungekey --create --keyfile=/etc/munge/munge.key
    chown munge:munge /etc/munge/munge.key
    chmod 600 /etc/munge/munge.key
fi
install -d -o munge -g munge -m 0755 /run/munge
if ! munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then
    install -o munge -g munge -m 0644 /dev/null "$dir/munged.pid"
    runuser -u munge -- munged --pid-file="$dir/munged.pid"
    started+=("$dir/munged.pid")
    for _ in $(seq 20); do munge -n 2>/dev/null | unmunge >/dev/null 2>&1 && break; sleep 0.5; done
fi

if ! alive "$dir/slurmctld.pid"; then
    slurmctld -f "$SLURM_CONF"
    started+=("$dir/slurmctld.pid")
fi
for _ in $(seq 60); do scontrol ping 2>/dev/null | grep -q UP && break; sleep 1; done
scontrol ping | grep -q UP || { say "slurmctld is not answering; see $dir/log/slurmctld.log"; exit 1; }
for n in "${nodes[@]}"; do
    if ! alive "$dir/slurmd-$n.pid"; then
        slurmd -f "$SLURM_CONF" -N "$n"
        started+=("$dir/slurmd-$n.pid")
    fi
done
for _ in $(seq 60); do
    states=$(sinfo -h -N -o %T 2>/dev/null | sort -u | tr '\n' ' ')
    [[ $states =~ ^(idle|mixed|allocated)\ $ ]] && break
    sleep 1
done
if ! [[ $states =~ ^(idle|mixed|allocated)\ $ ]]; then
    say "nodes are not ready ($states): $(scontrol show node | grep -o 'Reason=.*' | sort -u)"
    exit 1
fi
say "cluster up: nodes ${nodes[*]} ($cpus CPUs each), partition opg; SLURM_CONF=$SLURM_CONF"

# The job: the smoke profile, one CPU per task (cores are shared: each node is this machine),
# the actor hosts training OPG_DURATION under a time limit well beyond it.
mkdir -p runs
export OPG_DURATION=${OPG_DURATION:-2m}
t0=$(date +%s)
job=$(sbatch --parsable --cpus-per-task=1 --time=15:00 --output=runs/slurm-%j.out \
    ops/slurm/opg-multinode.sbatch)
job=${job%%;*}
root=${OPG_RUN_ROOT:-runs/slurm-$job}
say "submitted job $job (run root $root, job output runs/slurm-$job.out)"
last=
while squeue -h -j "$job" 2>/dev/null | grep -q .; do
    sleep 10
    line=$(grep -a 'iteration' "$root/learner.log" 2>/dev/null | tail -1 || true)
    [ -n "$line" ] && [ "$line" != "$last" ] && say "$line" && last=$line
done
say "job $job left the queue after $(($(date +%s) - t0)) s:" \
    "$(scontrol show job "$job" 2>/dev/null | grep -o 'JobState=[A-Z_]*\|ExitCode=[0-9:]*' | tr '\n' ' ')"
sed 's/^/  job output: /' "runs/slurm-$job.out" >&2 || true

# The learner host's progress and summary, read back.
echo "last progress line: $(grep -a 'iteration' "$root/learner.log" 2>/dev/null | tail -1)"
summary=$(grep -a '^{' "$root/learner.out" 2>/dev/null | tail -1 || true)
echo "summary: $summary"
python3 - "$summary" <<'EOF'
import json, sys
try:
    s = json.loads(sys.argv[1])
except ValueError:
    sys.exit("slurm-local: FAIL: no JSON summary from the learner host")
iteration = s.get("iteration") or 0
per_actor = ((s.get("bridge") or {}).get("summary") or {}).get("per_actor") or {}
print(f"slurm-local: learner iteration {iteration}; remote actors that contributed: {len(per_actor)}",
      file=sys.stderr)
if not (iteration > 0 and len(per_actor) > 0):
    sys.exit("slurm-local: FAIL: the learner did not train on remote actors")
print("slurm-local: OK", file=sys.stderr)
EOF
