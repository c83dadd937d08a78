#!/usr/bin/env bash
# One entry point for a fresh machine (Debian/Ubuntu, Python 3.11+):
#   ./dev.sh demo   set up .venv and run the main job: a simulated master–slave session
#                   (20 s, bag + report in out/session/; extra arguments go to exo_sim)
#   ./dev.sh report set up .venv and reproduce the paper's model results (out/model-report/)
#   ./dev.sh test   set up .venv and run the whole test suite (lint + pytest)
#   ./dev.sh setup  only set up .venv
#   ./dev.sh bench  set up .venv (it has the peers Pinocchio and MuJoCo) and run bench/
#   ./dev.sh mutants  set up .venv with mutmut and coverage and run the mutation testing of
#                   the safety-critical modules, all or [MODULE ...] (each run records its row
#                   in docs/mutation.json, docs/mutation.md is the table; --check: all fresh
#                   and meeting the goals?; outside the test suite)
# Re-running is cheap: the venv is reused and pip only installs what changed.
set -euo pipefail
cd "$(dirname "$0")"
ROOT=$PWD
VENV=${EXO_VENV:-$ROOT/.venv}
PY=${PYTHON:-python3}

# The test layers that start node processes, rclpy nodes or the VM (pyproject markers).
PROCESS_LAYERS="ros or netns or vcan"
VM_LAYER="vcan"
VM_CLOSED_LOOP="test/vm/test_vm_sim_suite.py::test_four_nodes_carry_the_leg_on_socketcan"

log() { printf '\033[1m[exo_ros]\033[0m %s\n' "$*"; }

setup() {
  if ! "$PY" -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null; then
    echo "exo_ros needs Python 3.11 or newer ($PY is $("$PY" -V 2>&1))" >&2
    exit 1
  fi
  if [ ! -x "$VENV/bin/python" ]; then
    if ! "$PY" -m venv "$VENV" 2>/dev/null; then
      if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
        log "installing python3-venv"
        apt-get update -qq && apt-get install -y -qq python3-venv >/dev/null
        "$PY" -m venv "$VENV"
      else
        echo "cannot create a venv: install python3-venv (sudo apt-get install python3-venv)" >&2
        exit 1
      fi
    fi
  fi
  local stamp="$VENV/.exo_ros-installed"
  local want
  want=$(cat requirements*.txt setup.py | sha256sum | cut -c1-16)
  if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
    log "installing dependencies into $VENV"
    "$VENV/bin/python" -m pip install -q --upgrade pip
    "$VENV/bin/python" -m pip install -q -r requirements-dev.txt
    echo "$want" > "$stamp"
  fi
  # Editable: the tests and the console scripts run this checkout's code.
  "$VENV/bin/python" -m pip install -q --no-deps --no-build-isolation -e . >/dev/null
  export PATH="$VENV/bin:$PATH" VIRTUAL_ENV="$VENV"
}

# The Debian packages the VM (and browser) layers need, as root and only what is missing; a
# layer whose packages are unavailable skips its tests (fails them under CI).
system_deps() {
  [ "$(id -u)" = 0 ] || return 0
  local script
  for script in scripts/vm-deps.sh scripts/browser-deps.sh; do
    if [ -x "$script" ]; then
      "$script" || log "$script failed: its tests will skip (fail under CI)"
    fi
  done
}

case "${1:-}" in
  setup)
    setup
    log "ready: source $VENV/bin/activate"
    ;;
  demo)
    shift
    setup
    export OPENBLAS_NUM_THREADS=1 ROS_AUTOMATIC_DISCOVERY_RANGE=${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}
    out=out/session-$(date +%Y%m%d-%H%M%S)
    log "simulated session: exo_sim --out $out $*"
    exo_sim --out "$out" "$@"
    ;;
  report)
    shift
    setup
    export OPENBLAS_NUM_THREADS=1
    out=${1:-out/model-report}
    log "model of the paper's subject (90 kg, 1.90 m) and its report into $out"
    exo_model params --mass 90 --height 1.90
    exo_model feasibility --mass 90 --height 1.90 || true
    exo_model report --mass 90 --height 1.90 --out "$out"
    ;;
  test)
    shift
    setup
    log "ruff"
    ruff check .
    if [ $# -gt 0 ]; then  # a selection of one's own: one pytest, as given
      system_deps
      log "pytest $* (inside an isolated network namespace where possible)"
      exec scripts/in-netns.sh python -m pytest --durations=25 "$@"
    fi
    # The whole suite in three layers, each inside an isolated network namespace where
    # possible. The unit layer (no node process, no VM: CPU-bound) runs on two workers while
    # the Debian packages of the later layers install beside it (they need the network, which
    # the tests' namespace has not). Then the node-process layer runs one test at a time, as
    # its timing is part of what it tests, and the VM layer beside it at the lowest CPU
    # priority: the emulated guest takes only the CPU the node processes leave idle, and its
    # checks are functional, never timing (test/vm/).
    status=0
    deps_log=$(mktemp)
    system_deps >"$deps_log" 2>&1 &
    deps_pid=$!
    log "pytest: the unit layer, on two workers (system packages installing beside it)"
    scripts/in-netns.sh python -m pytest -n 2 -m "not ($PROCESS_LAYERS)" --durations=15 || status=$?
    wait "$deps_pid" || true
    sed 's/^/  /' "$deps_log"
    vm_log=$(mktemp)
    log "pytest: the VM layer, at nice 19 beside the node-process layer (its output follows)"
    nice -n 19 scripts/in-netns.sh python -m pytest -p no:cacheprovider -m "$VM_LAYER" \
      --deselect "$VM_CLOSED_LOOP" --durations=10 >"$vm_log" 2>&1 &
    vm_pid=$!
    log "pytest: the node-process layer, one test at a time"
    scripts/in-netns.sh python -m pytest -m "($PROCESS_LAYERS) and not ($VM_LAYER)" \
      --durations=25 || status=$?
    log "pytest: the VM layer's output"
    vm_status=0
    wait "$vm_pid" || vm_status=$?
    cat "$vm_log"
    [ "$vm_status" = 0 ] || status=$vm_status
    # The four nodes' guest session watches its own watchdogs: starved at nice 19 it latched
    # REPLY_TIMEOUT, so it runs alone, at normal priority, after the process layer.
    log "pytest: the VM's four-node session, alone"
    scripts/in-netns.sh python -m pytest -p no:cacheprovider "$VM_CLOSED_LOOP" || status=$?
    exit "$status"
    ;;
  bench)
    shift
    setup
    "$VENV/bin/python" -m pip install -q -r requirements-bench.txt
    export OPENBLAS_NUM_THREADS=1
    for bench in bench/bench_*.py; do
      log "$bench"
      scripts/in-netns.sh python "$bench" "$@"
    done
    ;;
  mutants)
    shift
    setup
    "$VENV/bin/python" -m pip install -q -r requirements-mutants.txt
    export OPENBLAS_NUM_THREADS=1
    python scripts/mutants.py "$@"
    ;;
  *)
    sed -n '2,13p' "$0" | sed 's/^# \{0,1\}//'
    exit 2
    ;;
esac
