#!/usr/bin/env bash
# OPG across hosts as one Slurm heterogeneous job (issue #20; README "Across hosts").
#   component 0: the learner host, 1 task: replay, learner, evaluator and a bridge that listens
#                for actor hosts (`opg-launch --actors 0 --listen ...`)
#   component 1: the actor hosts, one task each: a bridge and OPG_ACTORS actors
#                (`opg-launch --role actors --connect ...`)
#
# Submit from the repository root (the binaries read configs/ relative to the working
# directory, and the job's working directory is the submit directory):
#   sbatch ops/slurm/opg-multinode.sbatch
#   OPG_CONFIG=configs/default.toml sbatch --time=4:00:00 ops/slurm/opg-multinode.sbatch
#
# Parameters: environment variables of the submitting shell (sbatch passes them on), read when
# the job starts. Every one has a default.
#   OPG_CONFIG        configuration all hosts run; must be the same file on every host
#                     (default configs/smoke.toml)
#   OPG_ACTORS        actors per actor host (default 2)
#   OPG_PORT          port of the learner host's bridge (default 7447 + job id mod 1000, so
#                     two jobs on one node do not collide)
#   OPG_DURATION      how long the actor hosts run, e.g. 90m, 2h, 1h30m, 300s; the learner host
#                     runs OPG_DRAIN longer (default: the job's time left, less OPG_MARGIN and
#                     OPG_DRAIN)
#   OPG_MARGIN        seconds the learner host stops before the time limit (default 120): its
#                     final checkpoint and replay's snapshot are written in that time
#   OPG_DRAIN         seconds between the actor hosts' stop and the learner host's (default 30):
#                     an actor host's bridge waits for the learner host to acknowledge all it sent
#   OPG_RUN_ROOT      folder for the run dirs and logs (default runs/slurm-<job id>)
#   OPG_CERTS_DIR     certificates made beforehand with ops/tls/make-certs.sh, holding learner/
#                     (its certificate naming the learner's address) and actors-0/, actors-1/,
#                     ...; default: made at job start in OPG_RUN_ROOT/certs, under a CA of this
#                     job only
#   OPG_LEARNER_ADDR  the address actor hosts connect to (default: component 0's node's
#                     address in Slurm, its NodeAddr, as IPv4 from `getent`)
#   OPG_BIN           folder of the binaries (default target/release)
#
# Requests: change them on the command line, one `:`-separated part per component (an option
# given without any `:` applies to every component), e.g. a GPU for the learner host and four
# actor hosts of 8 actors (a core per actor and one for the bridge):
#   OPG_ACTORS=8 sbatch --gres=gpu:1 : --ntasks=4 --cpus-per-task=9 ops/slurm/opg-multinode.sbatch
#SBATCH --job-name=opg
#SBATCH --output=slurm-opg-%j.out
#SBATCH --time=30:00
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=8
#SBATCH hetjob
#SBATCH --ntasks=2
#SBATCH --cpus-per-task=3
set -euo pipefail
cd "${SLURM_SUBMIT_DIR:-.}"

config=${OPG_CONFIG:-configs/smoke.toml}
actors=${OPG_ACTORS:-2}
port=${OPG_PORT:-$((7447 + SLURM_JOB_ID % 1000))}
margin=${OPG_MARGIN:-120}
drain=${OPG_DRAIN:-30}
root=${OPG_RUN_ROOT:-runs/slurm-$SLURM_JOB_ID}
bin=${OPG_BIN:-target/release}
hosts=${SLURM_NTASKS_HET_GROUP_1:?component 1 (the actor hosts) has no tasks}
mkdir -p "$root"

# Seconds in a duration as opg-launch reads it (2h, 45m, 1h30m, 90s; a bare number is seconds).
secs() {
    local d=$1
    [[ $d =~ ^[0-9]+$ ]] && { echo "$d"; return; }
    d=$(sed -E 's/([0-9]+)h/\1*3600+/; s/([0-9]+)m/\1*60+/; s/([0-9]+)s/\1+/' <<<"$d")
    echo $((${d}0))
}
# Seconds in Slurm's time left ([D-]HH:MM:SS, MM:SS), or nothing when the job has no limit.
left_secs() {
    local t d=0 h=0 m=0 s
    t=$(squeue -h -j "$SLURM_JOB_ID" -o %L | head -1)
    [[ $t =~ ^[0-9:-]+$ ]] || return 0
    [[ $t == *-* ]] && { d=${t%%-*}; t=${t#*-}; }
    IFS=: read -r -a p <<<"$t"
    s=${p[-1]}; ((${#p[@]} > 1)) && m=${p[-2]}; ((${#p[@]} > 2)) && h=${p[-3]}
    echo $((10#$d * 86400 + 10#$h * 3600 + 10#$m * 60 + 10#$s))
}
if [ -n "${OPG_DURATION:-}" ]; then
    actor_secs=$(secs "$OPG_DURATION")
else
    left=$(left_secs)
    actor_secs=$((${left:-0} - margin - drain))
    ((actor_secs > 0)) || { echo "opg: set OPG_DURATION (time left: ${left:-unlimited})" >&2; exit 2; }
fi
# The launchers stop themselves in order (actors, bridge, learner's checkpoint, replay's
# snapshot) at --max-duration, before Slurm's time limit signals every process at once.
learner_secs=$((actor_secs + drain))

# The learner's address, from Slurm: component 0's node, at the address Slurm itself reaches it
# by (its NodeAddr, the node name unless the cluster's configuration says otherwise).
node_addr() { scontrol show node "$1" | sed -n 's/.*NodeAddr=\([^ ]*\).*/\1/p'; }
learner_node=$(scontrol show hostnames "$SLURM_JOB_NODELIST_HET_GROUP_0" | head -1)
learner_node_addr=$(node_addr "$learner_node")
addr=${OPG_LEARNER_ADDR:-$(getent ahostsv4 "$learner_node_addr" | awk 'NR == 1 { print $1 }')}
# A node's own hosts file may map its name to loopback (Debian's 127.0.1.1), which actor hosts
# on other machines cannot dial: then take the node's first address instead.
if [[ -z ${OPG_LEARNER_ADDR:-} && $addr == 127.* ]]; then
    for n in $(scontrol show hostnames "$SLURM_JOB_NODELIST_HET_GROUP_1"); do
        [ "$(node_addr "$n")" = "$learner_node_addr" ] || { addr=$(hostname -I | awk '{ print $1 }'); break; }
    done
fi
[ -n "$addr" ] || { echo "opg: cannot resolve $learner_node; set OPG_LEARNER_ADDR" >&2; exit 2; }

# Certificates: the learner's must name the address the actor hosts dial (the bridge checks
# it). A CA made here signs this job's hosts only; its key is deleted once they are signed.
certs=${OPG_CERTS_DIR:-}
if [ -z "$certs" ]; then
    certs=$root/certs
    names=()
    for ((i = 0; i < hosts; i++)); do names+=("actors-$i"); done
    ops/tls/make-certs.sh "$certs" "learner=IP:$addr,DNS:$learner_node" "${names[@]}" >/dev/null
    rm -f "$certs/ca/ca.key"
fi
for ((i = -1; i < hosts; i++)); do
    h=actors-$i; ((i >= 0)) || h=learner
    [ -f "$certs/$h/host.pem" ] || { echo "opg: $certs/$h/host.pem is missing" >&2; exit 2; }
done

echo "opg: job $SLURM_JOB_ID: learner host $learner_node ($addr:$port), $hosts actor hosts" \
    "x $actors actors, config $config, actors ${actor_secs}s / learner ${learner_secs}s, run root $root"

# Each task's stderr (the progress lines) and stdout (the JSON summary at exit) go to files of
# their own in the run root; srun's %t is the task's rank within its component. srun is given
# each component's --cpus-per-task: Slurm 22.05's srun does not take it from the allocation,
# and where tasks are bound to CPUs each would get one.
srun --het-group=0 --cpus-per-task="$SLURM_CPUS_PER_TASK_HET_GROUP_0" \
    --output="$root/learner.out" --error="$root/learner.log" \
    "$bin/opg-launch" --config "$config" --run-dir "$root/learner" --actors 0 \
    --listen "quic/0.0.0.0:$port" --tls-dir "$certs/learner" --max-duration "${learner_secs}s" &
learner=$!
# Actor hosts retry until the learner host listens, so the two steps start in any order. Each
# task's name (actors-<rank>) keeps its actor ids for the run and picks its certificate.
# shellcheck disable=SC2016 # the single-quoted script is expanded by each task's own bash
srun --het-group=1 --cpus-per-task="$SLURM_CPUS_PER_TASK_HET_GROUP_1" \
    --output="$root/actors-%t.out" --error="$root/actors-%t.log" \
    bash -c 'exec "$0" --config "$1" --role actors --actors "$2" --host "actors-$SLURM_PROCID" \
        --run-dir "$3/actors-$SLURM_PROCID" --connect "$4" --tls-dir "$5/actors-$SLURM_PROCID" \
        --max-duration "$6"' \
    "$bin/opg-launch" "$config" "$actors" "$root" "quic/$addr:$port" "$certs" "${actor_secs}s" &
actor_hosts=$!

rc=0
wait "$learner" || rc=$?
# Normally the actor hosts stopped OPG_DRAIN seconds ago; if the learner host ended early,
# stop them (srun passes SIGTERM on to the step's processes, and each stops cleanly).
kill -TERM "$actor_hosts" 2>/dev/null || true
wait "$actor_hosts" || true
echo "opg: learner host exited $rc; progress: tail $root/learner.log; summary: $root/learner.out"
exit "$rc"
