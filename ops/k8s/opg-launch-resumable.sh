#!/bin/sh
# opg-launch for a learner host whose run directory outlives the process (the learner pod's
# PersistentVolume): adds --resume when --run-dir already holds a learner checkpoint, so the
# first start begins the run and every later start (a restarted container, a rescheduled pod)
# continues it. opg-launch refuses a run directory holding a run without --resume, and --resume
# where there is none; this picks the flag the same way it checks, from learner/checkpoints/latest.
# Installed in the image as /opt/opg/bin/opg-launch-resumable; takes opg-launch's flags.
set -eu
run_dir=""
want_run_dir=0
for arg in "$@"; do
    if [ "$want_run_dir" = 1 ]; then
        run_dir="$arg"
        want_run_dir=0
        continue
    fi
    case "$arg" in
        --run-dir) want_run_dir=1 ;;
        --run-dir=*) run_dir="${arg#--run-dir=}" ;;
        --resume)
            echo "opg-launch-resumable: leave out --resume; it is added when the run directory holds a checkpoint" >&2
            exit 2 ;;
    esac
done
if [ -z "$run_dir" ]; then
    echo "opg-launch-resumable: --run-dir DIR is needed (the persistent run directory)" >&2
    exit 2
fi
launch="$(dirname "$0")/opg-launch"
if [ -f "$run_dir/learner/checkpoints/latest" ]; then
    echo "opg-launch-resumable: $run_dir holds a run; continuing it (--resume)" >&2
    exec "$launch" "$@" --resume
fi
echo "opg-launch-resumable: $run_dir holds no checkpoint; starting a new run" >&2
exec "$launch" "$@"
