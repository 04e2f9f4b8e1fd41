#!/usr/bin/env bash
# Train A3C on every core: ./mpirun.sh [-n NPROCS] [--hostfile FILE] [--max-restarts K] [--transport auto|tcp]
# [training options...] (--help lists the training options). With --pretrain it runs a3c.pretrain instead
# (behaviour cloning and DAgger from a3c.expert; --pretrain --help lists its options). --max-restarts K relaunches a run that crashed with
# --resume, K times. --transport tcp sends every message between ranks over TCP, as between hosts (on one host,
# over loopback); auto leaves the choice to Open MPI (shared memory within a host, TCP between hosts).
#
# On first use it creates .venv here and installs the package into it, unless the active Python environment
# can already import a3c. NPROCS defaults to cores + 1: rank 0 applies gradients, every other rank is a worker.
set -euo pipefail

A3C_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"

# a3c_python EXTRA: print a python that can import a3c (and EXTRA's dependencies), bootstrapping .venv if needed.
a3c_python() {
    local extra="${1:-}" venv="$A3C_ROOT/.venv" probe="import a3c, envs, mpi4py, torch, gymnasium"
    [ "$extra" = test ] && probe="$probe, pytest, stable_baselines3, matplotlib"
    if [ -n "${VIRTUAL_ENV:-}${CONDA_PREFIX:-}" ] && [ "${VIRTUAL_ENV:-}" != "$venv" ] \
        && python -c "$probe" >/dev/null 2>&1; then
        command -v python
        return
    fi
    if ! [ -x "$venv/bin/python" ] || ! "$venv/bin/python" -c "$probe" >/dev/null 2>&1; then
        echo "a3c: setting up $venv (first run only)..." >&2
        command -v python3 >/dev/null || { echo "a3c: python3 is needed" >&2; exit 1; }
        [ -x "$venv/bin/python" ] || python3 -m venv "$venv" >&2
        "$venv/bin/python" -m pip install --quiet --upgrade pip >&2
        # Pin torch first: a looser resolve can pull a multi-GB CUDA build. A3C_TORCH overrides the pin.
        "$venv/bin/python" -m pip install --quiet "${A3C_TORCH:-torch==2.13.0}" >&2
        "$venv/bin/python" -m pip install --quiet -e "$A3C_ROOT${extra:+[$extra]}" >&2
    fi
    echo "$venv/bin/python"
}

# mpi_env: export what every mpirun of this project needs (a3c/mpi.env, which says why each is there).
mpi_env() {
    local line
    while IFS= read -r line || [ -n "$line" ]; do
        case "$line" in '' | '#'*) continue ;; esac
        export "${line?}"
    done < "$A3C_ROOT/a3c/mpi.env"
}

# tcp_env HOSTFILE: point-to-point messages over TCP only. The ob1 layer is the one that honours the btl list
# (UCX, where it loads, would pick its own transports), and "self" is each rank's route to itself. Open MPI's
# TCP skips the loopback interface by default, so on one host it is named explicitly.
tcp_env() {
    export OMPI_MCA_pml=ob1 OMPI_MCA_btl=tcp,self
    [ -n "$1" ] || export OMPI_MCA_btl_tcp_if_include=lo
}

# run_job MPIRUN ARGS...: the job in its own session, so a terminal's Ctrl-C reaches only this script, which
# turns it (and a scheduler's TERM or a HUP) into SIGUSR1. mpirun forwards that to every rank and lets the job
# end in order, where its own answer to INT or TERM is to kill every rank within half a second. A second
# signal asks mpirun for that hard stop. Sets job_rc and job_signal.
run_job() {
    job_signal=""
    setsid "$@" &
    local child=$!
    # shellcheck disable=SC2064
    for s in INT TERM HUP; do trap "forward_stop $s $child" "$s"; done
    while kill -0 "$child" 2>/dev/null; do
        wait "$child" 2>/dev/null || true
    done
    set +e
    wait "$child" 2>/dev/null
    job_rc=$?
    set -e
    trap - INT TERM HUP
}

forward_stop() {
    if [ -z "$job_signal" ]; then
        job_signal="$1"
        echo "mpirun.sh: SIG$1: asking every rank to stop after writing last.pt (again to stop at once)" >&2
        kill -USR1 "$2" 2>/dev/null || true
    else
        kill -TERM "$2" 2>/dev/null || true
    fi
}

main() {
    local nprocs="" hostfile="" max_restarts=0 transport=auto args=() module=a3c.train
    while [ $# -gt 0 ]; do
        case "$1" in
            -n|-np) [ $# -ge 2 ] || { echo "mpirun.sh: error: $1 needs a number" >&2; exit 2; }
                    nprocs="$2"; shift 2 ;;
            --hostfile) [ $# -ge 2 ] || { echo "mpirun.sh: error: --hostfile needs a file" >&2; exit 2; }
                        hostfile="$2"; shift 2 ;;
            --max-restarts) [ $# -ge 2 ] || { echo "mpirun.sh: error: --max-restarts needs a number" >&2; exit 2; }
                            max_restarts="$2"; shift 2 ;;
            --transport) [ $# -ge 2 ] || { echo "mpirun.sh: error: --transport needs auto or tcp" >&2; exit 2; }
                         transport="$2"; shift 2 ;;
            --pretrain) module=a3c.pretrain; shift ;;
            *) args+=("$1"); shift ;;
        esac
    done
    if [ -n "$nprocs" ] && ! [[ "$nprocs" =~ ^[0-9]+$ && "$nprocs" -ge 2 ]]; then
        echo "mpirun.sh: error: -n must be a whole number >= 2 (rank 0 plus at least one worker), got '$nprocs'" >&2
        exit 2
    fi
    if ! [[ "$max_restarts" =~ ^[0-9]+$ ]]; then
        echo "mpirun.sh: error: --max-restarts must be a whole number >= 0, got '$max_restarts'" >&2
        exit 2
    fi
    if [ "$transport" != auto ] && [ "$transport" != tcp ]; then
        echo "mpirun.sh: error: --transport must be auto or tcp, got '$transport'" >&2
        exit 2
    fi
    if [ "$module" = a3c.pretrain ] && [ "$max_restarts" != 0 ]; then
        echo "mpirun.sh: error: --max-restarts needs a run to resume, and --pretrain does not resume" >&2
        exit 2
    fi
    if [ -n "$hostfile" ] && ! [ -r "$hostfile" ]; then
        echo "mpirun.sh: error: --hostfile $hostfile is not a readable file" >&2
        exit 2
    fi
    nprocs="${nprocs:-$(( $(nproc) + 1 ))}"
    local py
    py="$(a3c_python)"
    for a in "${args[@]+"${args[@]}"}"; do
        if [ "$a" = -h ] || [ "$a" = --help ]; then
            exec "$py" -m "$module" --help
        fi
    done
    # Check the options before any rank starts: a bad value gets one line, not a job abort. It also names the
    # run folder, so that a restart can resume it.
    local run_dir resume=()
    if [ "$module" = a3c.pretrain ]; then
        run_dir="$("$py" -m a3c.pretrain --print-run-dir "${args[@]+"${args[@]}"}")" || exit $?
    else
        run_dir="$("$py" -m a3c.rundir --print-run-dir "${args[@]+"${args[@]}"}")" || exit $?
    fi
    mpi_env
    if [ "$transport" = tcp ]; then tcp_env "$hostfile"; fi
    local mpirun
    mpirun="$(dirname "$py")/mpirun"
    [ -x "$mpirun" ] || mpirun="mpirun"
    local restarts=0
    while true; do
        run_job "$mpirun" -n "$nprocs" ${hostfile:+--hostfile "$hostfile"} \
            -x OMP_NUM_THREADS -x PYTHONUNBUFFERED=1 -x SDL_NO_SIGNAL_HANDLERS \
            "$py" -m mpi4py -m "$module" --run-dir "$run_dir" "${args[@]+"${args[@]}"}" "${resume[@]+"${resume[@]}"}"
        if [ -n "$job_signal" ]; then
            case "$job_signal" in INT) exit 130 ;; TERM) exit 143 ;; *) exit 129 ;; esac
        fi
        # 0: done; 2: a user mistake, which a restart would only repeat
        if [ "$job_rc" -eq 0 ] || [ "$job_rc" -eq 2 ] || [ "$restarts" -ge "$max_restarts" ]; then
            exit "$job_rc"
        fi
        restarts=$((restarts + 1))
        echo "mpirun.sh: the run ended with exit code $job_rc; restart $restarts of $max_restarts: --resume $run_dir" >&2
        resume=(--resume "$run_dir")
        sleep 2
    done
}

if [ "${BASH_SOURCE[0]}" = "$0" ]; then
    main "$@"
fi
