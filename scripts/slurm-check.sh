#!/usr/bin/env bash
# The cluster path end to end: a one-node Slurm cluster from Debian's packages (munge, slurmctld,
# slurmd on this machine), a tiny `caql sweep --slurm` submitted through `sbatch --wait`, and
# `caql report` on the run folders the array wrote. Needs root (CI runs as root).
#
#   bash scripts/slurm-check.sh [CAQL_BINARY] [OUT]
#
# Every wait is bounded, and the daemons are stopped on the way out, so a cluster that does not
# come up fails this script within minutes instead of hanging the CI run.
set -euo pipefail
caql=$(realpath "${1:-target/release/caql}")
out=$(realpath -m "${2:-target/slurm-sweep}")
host=$(hostname -s)
cpus=$(nproc)

[ "$(id -u)" -eq 0 ] || { echo "slurm-check: run as root (it starts system daemons)" >&2; exit 1; }
if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
    munge slurmctld slurmd slurm-client >/dev/null
fi

stop() {
  pkill -x slurmd 2>/dev/null || true
  pkill -x slurmctld 2>/dev/null || true
  pkill -x munged 2>/dev/null || true
  sleep 1
}
# Daemons left by an earlier run would hold the ports and the old state: start clean.
stop
trap stop EXIT

mkdir -p /etc/munge /var/lib/munge /var/log/munge /run/munge /etc/slurm \
  /var/spool/slurmctld /var/spool/slurmd /var/log/slurm
if [ ! -s /etc/munge/munge.key ]; then
  dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none
fi
chown -R munge:munge /etc/munge /var/lib/munge /var/log/munge /run/munge
chmod 0700 /etc/munge
chmod 0400 /etc/munge/munge.key
rm -rf /var/spool/slurmctld/* /var/spool/slurmd/*

cat > /etc/slurm/slurm.conf <<EOF
ClusterName=caql-check
SlurmctldHost=$host
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=/var/spool/slurmctld
SlurmdSpoolDir=/var/spool/slurmd
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
SlurmctldTimeout=30
SlurmdTimeout=30
SlurmctldLogFile=/var/log/slurm/slurmctld.log
SlurmdLogFile=/var/log/slurm/slurmd.log
NodeName=$host CPUs=$cpus State=UNKNOWN
PartitionName=main Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF

runuser -u munge -- munged
timeout 20 bash -c 'until munge -n </dev/null | unmunge >/dev/null 2>&1; do sleep 0.5; done'
slurmctld -c
slurmd -c
if ! timeout 60 bash -c "until sinfo -h -N -o %T 2>/dev/null | grep -qx idle; do sleep 1; done"; then
  echo "slurm-check: the node never became idle" >&2
  tail -5 /var/log/slurm/slurmctld.log /var/log/slurm/slurmd.log >&2 || true
  exit 1
fi

rm -rf "$out"
"$caql" --quiet --backend cpu sweep --slurm --scenarios isr --methods qmdp,no-coord --seeds 1,2 \
  --set learn.transitions=2000 --set eval.trials=10 --set eval.horizon=20 -o "$out"
if ! timeout 300 sbatch --wait "$out/sweep.sbatch" >/dev/null; then
  echo "slurm-check: the array failed or ran past 300 s" >&2
  cat "$out"/slurm-*.out >&2 2>/dev/null || true
  exit 1
fi

runs=("$out"/isr-*)
[ "${#runs[@]}" -eq 4 ] || { echo "slurm-check: expected 4 run folders, found ${#runs[@]}" >&2; exit 1; }
report=$("$caql" --quiet --backend cpu report "${runs[@]}")
# One row (ISR*), both methods, each over the two seeds the array ran.
for want in "| no-coord | qmdp |" "| ISR* |"; do
  grep -qF "$want" <<<"$report" || { echo "slurm-check: the report lacks '$want'" >&2; exit 1; }
done
[ "$(grep -o '2 seeds' <<<"$report" | wc -l)" -eq 2 ] || {
  echo "slurm-check: the report does not average two seeds per method: $report" >&2; exit 1; }
echo "slurm-check: 4 array tasks ran through sbatch and caql report read them"
