#!/usr/bin/env bash
# End-to-end test of `ensemble slurm` on a real single-node Slurm cluster on
# loopback: install Debian's Slurm and munge, start the daemons, run a small
# sweep as a 3-shard job array plus a dependent merge job, check that the
# merged tables equal a local run, check that shards with failed trials
# still merge and that a shard that cannot run cancels the merge, and stop
# the daemons by PID. Needs root (apt-get) and no running Slurm.
#
# Usage: scripts/slurm-ci.sh [path/to/ensemble]
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/.." && pwd)
BIN=$(realpath "${1:-$ROOT/target/debug/ensemble}")
WORK=$(mktemp -d /tmp/ensemble-slurm.XXXXXX)
PIDS=()
POLICY_CREATED=0

log() { echo "[slurm-ci] $*"; }

stop_daemons() {
  local pid
  for pid in "${PIDS[@]}"; do kill -TERM "$pid" 2>/dev/null || true; done
  for _ in $(seq 1 50); do
    local alive=0
    for pid in "${PIDS[@]}"; do kill -0 "$pid" 2>/dev/null && alive=1; done
    [ "$alive" = 0 ] && break
    sleep 0.2
  done
  for pid in "${PIDS[@]}"; do kill -KILL "$pid" 2>/dev/null || true; done
  PIDS=()
}

cleanup() {
  local rc=$?
  stop_daemons
  [ "$POLICY_CREATED" = 1 ] && rm -f /usr/sbin/policy-rc.d
  if [ "$rc" != 0 ]; then
    log "FAILED (exit $rc); logs:"
    for f in "$WORK"/*.log; do [ -f "$f" ] && { echo "--- $f"; tail -n 40 "$f"; }; done
  fi
  rm -rf "$WORK"
  exit "$rc"
}
trap cleanup EXIT

# --- install
if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null || ! command -v sbatch >/dev/null; then
  log "installing slurmctld slurmd slurm-client munge"
  if [ ! -e /usr/sbin/policy-rc.d ]; then
    printf '#!/bin/sh\nexit 101\n' > /usr/sbin/policy-rc.d
    chmod +x /usr/sbin/policy-rc.d
    POLICY_CREATED=1
  fi
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq >/dev/null
  apt-get install -y -qq --no-install-recommends slurmctld slurmd slurm-client munge >/dev/null
  if [ "$POLICY_CREATED" = 1 ]; then rm -f /usr/sbin/policy-rc.d; POLICY_CREATED=0; fi
fi

# --- munge
[ -f /etc/munge/munge.key ] || mungekey --create
chown munge:munge /etc/munge/munge.key && chmod 0400 /etc/munge/munge.key
mkdir -p /run/munge /var/lib/munge /var/log/munge
chown munge:munge /run/munge /var/lib/munge /var/log/munge
chmod 0755 /run/munge
chmod go-w /var/lib/munge /var/log/munge /etc/munge
setpriv --reuid=munge --regid=munge --init-groups munged --foreground >"$WORK/munged.log" 2>&1 &
PIDS+=($!)
for _ in $(seq 1 50); do [ -S /run/munge/munge.socket.2 ] && break; sleep 0.1; done
[ -S /run/munge/munge.socket.2 ] || { log "munged did not start"; exit 1; }

# --- slurm on loopback
HOST=$(hostname -s)
ADDR=$(getent hosts "$(hostname)" | awk '{print $1; exit}')
case "$ADDR" in
  127.*) ;;
  *) log "the hostname must resolve to a loopback address (got '${ADDR:-nothing}')"; exit 1 ;;
esac
mkdir -p "$WORK/state" "$WORK/spool"
export SLURM_CONF="$WORK/slurm.conf"
cat > "$SLURM_CONF" <<CONF
ClusterName=ensembleci
SlurmctldHost=localhost($ADDR)
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CommunicationParameters=NoCtldInAddrAny,NoInAddrAny
StateSaveLocation=$WORK/state
SlurmdSpoolDir=$WORK/spool
SlurmctldPidFile=$WORK/slurmctld.pid
SlurmdPidFile=$WORK/slurmd.pid
SlurmctldLogFile=$WORK/slurmctld.log
SlurmdLogFile=$WORK/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
MailProg=/bin/true
SchedulerParameters=batch_sched_delay=0
DependencyParameters=kill_invalid_depend
MinJobAge=600
ReturnToService=2
NodeName=$HOST NodeAddr=$ADDR CPUs=$(nproc) State=UNKNOWN
PartitionName=ci Nodes=ALL Default=YES MaxTime=INFINITE State=UP
CONF
echo "CgroupPlugin=cgroup/v1" > "$WORK/cgroup.conf"
slurmctld -D -f "$SLURM_CONF" >"$WORK/slurmctld.out.log" 2>&1 &
PIDS+=($!)
slurmd -D -f "$SLURM_CONF" >"$WORK/slurmd.out.log" 2>&1 &
PIDS+=($!)
for _ in $(seq 1 100); do
  state=$(sinfo -h -o %T 2>/dev/null | head -n 1 || true)
  [ "$state" = idle ] && break
  sleep 0.2
done
[ "${state:-}" = idle ] || { log "the node did not become idle (state '${state:-}')"; exit 1; }
log "slurm is up on $ADDR"

job_state() { scontrol show job "$1" 2>/dev/null | sed -n 's/.*JobState=\([A-Z_]*\).*/\1/p' | head -n 1; }
wait_state() { # job-id wanted-state... ; prints the final state
  local id=$1; shift
  for _ in $(seq 1 300); do
    local s; s=$(job_state "$id")
    for want in "$@"; do [ "$s" = "$want" ] && { echo "$s"; return 0; }; done
    case "$s" in COMPLETED|FAILED|CANCELLED|TIMEOUT|NODE_FAIL|OUT_OF_MEMORY) echo "$s"; return 0 ;; esac
    sleep 0.2
  done
  echo "TIMEOUT_WAITING"
}

SPEC="$ROOT/sweeps/smoke.toml"
cd "$WORK"

# --- a 3-shard array plus merge equals a local run
out=$("$BIN" slurm "$SPEC" --shards 3 --out "$WORK/sharded" --replicates 12 --timeseries --submit)
echo "$out"
merge_id=$(echo "$out" | sed -n 's/^merge_job_id=//p')
array_id=$(echo "$out" | sed -n 's/^array_job_id=//p')
s=$(wait_state "$merge_id" COMPLETED)
[ "$s" = COMPLETED ] || { log "merge job $merge_id ended $s"; cat "$WORK"/sharded/slurm/*.out 2>/dev/null || true; exit 1; }
"$BIN" sweep "$SPEC" --out "$WORK/local" --replicates 12 --timeseries --quiet
"$BIN" check --exact --baseline "$WORK/local" --candidate "$WORK/sharded"
log "array $array_id + merge $merge_id: merged tables equal the local run"

# --- failed trials (max_events = 1 fails every one: the shards exit 1) still
# merge: the merge writes the tables and fails itself (exit 1)
out=$("$BIN" slurm "$SPEC" --shards 3 --out "$WORK/trialsfail" --replicates 6 --set max_events=1 --submit)
merge_id=$(echo "$out" | sed -n 's/^merge_job_id=//p')
s=$(wait_state "$merge_id" FAILED)
[ "$s" = FAILED ] || { log "merge job $merge_id after shards with failed trials ended $s, not FAILED"; exit 1; }
[ -e "$WORK/trialsfail/trials.parquet" ] || { log "no tables after shards with failed trials"; exit 1; }
log "shards with failed trials merged (merge job $merge_id exited 1)"

# --- a shard that cannot run (exit 3: its spec is gone) cancels the merge
cp "$SPEC" "$WORK/gone.toml"
"$BIN" slurm "$WORK/gone.toml" --shards 3 --out "$WORK/failing" --replicates 6 > /dev/null
rm "$WORK/gone.toml"
jid=$(sbatch --parsable "$WORK/failing/slurm/shards.sbatch" | cut -d';' -f1)
merge_id=$(sbatch --parsable --dependency=afterok:"$jid" --kill-on-invalid-dep=yes "$WORK/failing/slurm/merge.sbatch" | cut -d';' -f1)
s=$(wait_state "$merge_id" CANCELLED)
[ "$s" = CANCELLED ] || { log "merge job $merge_id after a failing shard ended $s, not CANCELLED"; exit 1; }
[ ! -e "$WORK/failing/trials.parquet" ] || { log "a merge ran after a failing shard"; exit 1; }
log "a failing shard cancelled merge job $merge_id"

stop_daemons
log "passed"
