#!/usr/bin/env bash
# Soak test: kill -9 a random rank of a running training KILLS times, resuming after each, and report.
#
#   tests/soak.sh [KILLS=20] [RUN_DIR=/tmp/a3c-soak]
#
# Each round resumes the run (the first one starts it), waits until it trains and then 1-9 s more, kills -9
# one random rank (rank 0 or a worker), and checks that the job is gone within 15 s with no process left and
# that last.pt loads. Per kill it prints the frame the run had reached (its console, every 0.2 s) and the frame
# last.pt holds: the difference is what the kill cost. Checkpoints are written every 2 s, so some kills land
# mid-write. The next round's resume must then train; a final resume checks the last kill.
set -uo pipefail
cd "$(dirname "$0")/.."
source ./mpirun.sh
set +e  # mpirun.sh sets -e; here failing commands are what is measured
kills="${1:-20}"
run_dir="${2:-/tmp/a3c-soak}"
py="$(a3c_python)"
mpi_env
mpirun="$(dirname "$py")/mpirun"
[ -x "$mpirun" ] || mpirun=mpirun
rm -rf "$run_dir"
log="$run_dir.log"

# ranks_of DIR: "PID RANK" for each python rank training in DIR (mpirun's own command line matches the
# pattern too; its argv[0] is not python).
ranks_of() {
    local p argv0
    for p in $(pgrep -f "a3c.train .*$1" | sort -n); do
        argv0="$(tr '\0' '\n' </proc/"$p"/cmdline 2>/dev/null | head -1)"
        [[ "$(basename "$argv0")" == python* ]] || continue
        echo "$p $(tr '\0' '\n' </proc/"$p"/environ 2>/dev/null | sed -n 's/^OMPI_COMM_WORLD_RANK=//p')"
    done
}

common=(--total-frames 100000000 --checkpoint-interval 2 --log-interval 0.2)
ok=0 resumed=0 bad_load=0 slow=0 orphans=0 lost_total=0
printf '%-5s %-8s %12s %12s %10s %8s\n' kill victim reached saved lost ended_s
for ((k = 1; k <= kills; k++)); do
    if [ "$k" -eq 1 ]; then args=(--run-dir "$run_dir"); else args=(--resume "$run_dir"); fi
    "$mpirun" -n 3 -x OMP_NUM_THREADS "$py" -m mpi4py -m a3c.train "${args[@]}" "${common[@]}" >"$log" 2>&1 &
    job=$!
    # Wait until it trains (a progress line), then a random moment more.
    for _ in $(seq 600); do grep -q '^\[' "$log" && break; kill -0 "$job" 2>/dev/null || break; sleep 0.1; done
    if ! kill -0 "$job" 2>/dev/null; then
        echo "round $k: the run ended by itself:"; tail -5 "$log"; break
    fi
    [ "$k" -gt 1 ] && grep -q "resuming $run_dir" "$log" && resumed=$((resumed + 1))
    sleep "$(( RANDOM % 8 + 1 )).$(( RANDOM % 10 ))"
    mapfile -t ranks < <(ranks_of "$run_dir")
    victim_index=$(( RANDOM % ${#ranks[@]} ))
    reached=$(grep -o 'frames [0-9,]*/' "$log" | tail -1 | tr -dc '0-9')
    start=$(date +%s.%N)
    read -r victim_pid victim_rank <<<"${ranks[$victim_index]}"
    kill -9 "$victim_pid"
    wait "$job" 2>/dev/null
    ended=$(python3 -c "import time; print(f'{time.time() - $start:.1f}')")
    python3 -c "import sys; sys.exit(0 if $ended < 15 else 1)" || slow=$((slow + 1))
    sleep 0.5
    left=$(pgrep -f "a3c.train .*$run_dir" | wc -l)
    [ "$left" -gt 0 ] && { orphans=$((orphans + 1)); pkill -9 -f "a3c.train .*$run_dir"; }
    if saved=$("$py" -c "from a3c.checkpoint import load; print(load('$run_dir/checkpoints/last.pt')['frames'])" 2>&1); then
        ok=$((ok + 1))
        lost=$(( ${reached:-0} - saved )); [ "$lost" -lt 0 ] && lost=0
        lost_total=$((lost_total + lost))
    else
        bad_load=$((bad_load + 1)); lost="?"
    fi
    victim="rank $victim_rank"
    printf '%-5s %-8s %12s %12s %10s %8s\n' "$k" "$victim" "${reached:-0}" "$saved" "$lost" "$ended"
done
# A last resume shows the run still continues after the final kill.
"$mpirun" -n 3 -x OMP_NUM_THREADS "$py" -m mpi4py -m a3c.train --resume "$run_dir" "${common[@]}" >"$log" 2>&1 &
job=$!
for _ in $(seq 600); do grep -q '^\[' "$log" && break; sleep 0.1; done
kill -USR1 "$job"; wait "$job" 2>/dev/null
final_ok=0
grep -q "resuming $run_dir" "$log" && grep -q '^\[' "$log" && final_ok=1
echo
echo "kills: $kills; resumes that trained: $((resumed + final_ok)) of $kills; checkpoints that loaded: $ok of $kills (failed: $bad_load)"
echo "jobs not gone within 15 s: $slow; rounds with processes left over: $orphans"
echo "frames lost per kill (console progress minus last.pt, checkpoint every 2 s): mean $(( lost_total / (ok > 0 ? ok : 1) ))"
[ "$bad_load" -eq 0 ] && [ "$slow" -eq 0 ] && [ "$orphans" -eq 0 ] && [ "$((resumed + final_ok))" -eq "$kills" ]
