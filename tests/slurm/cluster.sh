#!/usr/bin/env bash
# A single-node Slurm cluster on this machine for the Slurm test (tests/slurm.rs), as root.
#
#   conf=$(tests/slurm/cluster.sh start)
#       installs slurm-wlm + munge if missing (apt), starts munged, slurmctld and slurmd with a
#       private slurm.conf for this host, waits until `sinfo` shows the node idle, and prints
#       the SLURM_CONF to export for Slurm's commands (`export SLURM_CONF=$conf`)
#   tests/slurm/cluster.sh stop
#       stops the daemons `start` started, by their pids
#
# Everything lives under $MOC_SLURM_STATE (default /tmp/moc-slurm): slurm.conf, spool, state,
# logs and the pid files of the daemons started here; /etc/slurm is not touched. A Slurm that
# already answers `sinfo` is used as it is: `start` starts nothing (and prints the caller's
# SLURM_CONF, maybe empty: the system's), `stop` stops nothing.
set -euo pipefail

state=${MOC_SLURM_STATE:-/tmp/moc-slurm}
conf=$state/slurm.conf
log() { echo "slurm cluster: $*" >&2; }

# Pids of the daemons started here, one file each (stop kills exactly these).
pidfile() { echo "$state/started-$1.pid"; }

start_daemon() { # name, command...
  local name=$1
  shift
  # Output to a file, not the caller's terminal or pipe (a daemon holding a pipe open would
  # keep a `| tee` of the caller waiting).
  "$@" </dev/null >"$state/$name.out" 2>&1 &
  echo $! >"$(pidfile "$name")"
}

wait_for() { # seconds, description, command...
  local seconds=$1 what=$2
  shift 2
  for _ in $(seq $((seconds * 10))); do
    if "$@" >/dev/null 2>&1; then return 0; fi
    sleep 0.1
  done
  log "timed out after ${seconds}s waiting for $what"
  return 1
}

node_idle() { [ "$(sinfo --noheader --format=%t 2>/dev/null | head -1)" = idle ]; }

start() {
  if [ "$(id -u)" -ne 0 ]; then
    log "start needs root (it installs packages and runs the daemons)"
    exit 1
  fi
  if [ -e "$(pidfile slurmctld)" ] && kill -0 "$(cat "$(pidfile slurmctld)")" 2>/dev/null; then
    log "already started (pid files in $state)"
    echo "$conf"
    return 0
  fi
  if command -v sinfo >/dev/null && sinfo >/dev/null 2>&1; then
    log "a Slurm cluster already answers sinfo: using it, starting nothing"
    echo "${SLURM_CONF:-}"
    return 0
  fi
  local missing=()
  for pkg in slurm-wlm munge; do
    dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
  done
  if [ ${#missing[@]} -gt 0 ]; then
    log "installing ${missing[*]}"
    apt-get update -qq >&2
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" >&2
  fi
  mkdir -p "$state"/ctld "$state"/slurmd
  local host
  host=$(hostname -s)

  # munge: the package creates a key; its daemon is not started in a container.
  [ -s /etc/munge/munge.key ] || mungekey -c >&2
  mkdir -p /run/munge /var/log/munge /var/lib/munge
  chown -R munge:munge /etc/munge /run/munge /var/log/munge /var/lib/munge
  if munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then
    log "munged already runs: using it"
  else
    start_daemon munged setpriv --reuid=munge --regid=munge --init-groups /usr/sbin/munged -F
    wait_for 10 munged sh -c 'munge -n | unmunge'
  fi

  # slurm.conf: this host is controller and only node, with the CPUs and memory slurmd sees,
  # reached on the loopback address (a CI container's hostname may not resolve).
  local node
  node="$(slurmd -C | head -1) NodeAddr=127.0.0.1"
  cat >"$conf" <<EOF
# Written by tests/slurm/cluster.sh: a single-node cluster for moc's Slurm test.
ClusterName=moc-test
SlurmctldHost=$host(127.0.0.1)
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
MpiDefault=none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
StateSaveLocation=$state/ctld
SlurmdSpoolDir=$state/slurmd
SlurmctldPidFile=$state/slurmctld.pid
SlurmdPidFile=$state/slurmd.pid
SlurmctldLogFile=$state/slurmctld.log
SlurmdLogFile=$state/slurmd.log
$node
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF
  export SLURM_CONF=$conf
  # -D: stay in the foreground, so $! is the daemon's pid; -i: ignore saved state of a
  # previous cluster in $state.
  start_daemon slurmctld slurmctld -D -i
  wait_for 20 slurmctld scontrol ping
  start_daemon slurmd slurmd -D
  wait_for 30 "the node to be idle" node_idle
  log "up: $(sinfo --noheader --format='%P %D %t %C' | head -1) (SLURM_CONF=$conf)"
  echo "$conf"
}

stop() {
  local name pid
  for name in slurmd slurmctld munged; do
    [ -e "$(pidfile "$name")" ] || continue
    pid=$(cat "$(pidfile "$name")")
    if kill "$pid" 2>/dev/null; then
      for _ in $(seq 100); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
      if kill -0 "$pid" 2>/dev/null; then
        log "$name ($pid) did not stop in 10 s: SIGKILL"
        kill -9 "$pid" 2>/dev/null || true
      fi
      log "stopped $name ($pid)"
    fi
    rm -f "$(pidfile "$name")"
  done
}

case "${1:-}" in
  start) start ;;
  stop) stop ;;
  *)
    echo "usage: $0 start|stop" >&2
    exit 2
    ;;
esac
