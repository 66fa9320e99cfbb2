#!/usr/bin/env bash
# Regenerate results/paper/: run the shipped sweeps behind the paper's figures
# (with trajectories) into results/paper/runs/NAME and plot them into
# results/paper/*.png. See results/paper/README.md for what each figure shows.
#
#   scripts/paper.sh              # build the release binary, run everything
#   ENSEMBLE=path/to/ensemble scripts/paper.sh   # use a given binary
#   THREADS=4 scripts/paper.sh    # worker threads per sweep (default: all cores)
#
# Every sweep is rerun from scratch (its runs/ folder is replaced), with the
# replicates of its spec. On two cores the sweeps and plots took 19 s after
# the build before the agreement sweeps came (micro_sensing, 14 s, the
# longest); the two agreement sweeps add about 3 minutes, the exploration and
# LNA sweeps (with --timeseries for lna) about 5 s, the dwell sweep 12 s, the memory sweep 21 s and the motion sweep 38 s. Each sweep's time
# and the total are printed.
# paper_choices runs without --timeseries: its figures need only the trials.
set -euo pipefail

cd "$(dirname "$0")/.."
OUT=results/paper
RUNS=$OUT/runs
THREADS=${THREADS:-0}

if [ -n "${ENSEMBLE:-}" ]; then
    BIN=$ENSEMBLE
else
    cargo build --release --quiet
    BIN=target/release/ensemble
fi

mkdir -p "$RUNS"
START=$(date +%s)

step() { echo "== $*" >&2; }

# sweep NAME SPEC [ARGS...]: a fresh sweep with timeseries into runs/NAME.
sweep() {
    local name=$1 spec=$2
    shift 2
    local t0
    t0=$(date +%s)
    rm -rf "${RUNS:?}/$name"
    "$BIN" sweep "$spec" --timeseries --quiet --threads "$THREADS" --out "$RUNS/$name" "$@"
    echo "   $name: $(( $(date +%s) - t0 )) s" >&2
}

# plot NAME.png DIR [ARGS...]
plot() {
    local file=$1 dir=$2
    shift 2
    "$BIN" plot "$dir" --out "$OUT/$file" "$@"
}

step "Figs. 2a, 2b: open-loop pairwise SSA with the captions' rates"
sweep ssa1 sweeps/ssa1.toml
plot fig2a.png "$RUNS/ssa1" --kind trajectories
sweep ssa1_meanfield sweeps/ssa1.toml --set reference=pairwise_mean_field
plot fig2a-meanfield.png "$RUNS/ssa1_meanfield" --kind trajectories
sweep ssa2 sweeps/ssa2.toml
plot fig2b.png "$RUNS/ssa2" --kind trajectories
sweep ssa2_meanfield sweeps/ssa2.toml --set reference=pairwise_mean_field
plot fig2b-meanfield.png "$RUNS/ssa2_meanfield" --kind trajectories

step "Figs. 3a, 3b: controlled pairwise SSA (Extrande)"
sweep ssa1c sweeps/ssa1c.toml
plot fig3a.png "$RUNS/ssa1c" --kind trajectories
sweep ssa2c sweeps/ssa2c.toml
plot fig3b.png "$RUNS/ssa2c" --kind trajectories

step "Figs. 4a, 4b, 5a, 5b: point robots under feedback"
for f in fig4a fig4b fig5a fig5b; do
    sweep "$f" "sweeps/$f.toml"
    plot "$f.png" "$RUNS/$f" --kind trajectories
done

step "Mean field: pairwise vs triadic SSA against the replicator and K - K^T"
sweep meanfield sweeps/meanfield.toml
plot meanfield.png "$RUNS/meanfield" --kind heatmap --x ssa.network --y reference --metric rmse_of_mean
plot meanfield-pairwise.png "$RUNS/meanfield" --kind band --cell 0
plot meanfield-triadic.png "$RUNS/meanfield" --kind band --cell 2

step "Paper choices: Extrande vs frozen rates, pairwise vs triadic, gain x N"
rm -rf "${RUNS:?}/paper_choices"
t0=$(date +%s)
"$BIN" sweep sweeps/paper_choices.toml --quiet --threads "$THREADS" --out "$RUNS/paper_choices"
echo "   paper_choices: $(( $(date +%s) - t0 )) s" >&2
plot choices-method.png "$RUNS/paper_choices" --kind heatmap --x control.method --y init.N \
    --where ssa.network=pairwise --where control.gains.10=3.06
plot choices-gain.png "$RUNS/paper_choices" --kind heatmap --x control.gains.10 --y init.N \
    --where ssa.network=pairwise --where control.method=extrande
plot choices-network.png "$RUNS/paper_choices" --kind heatmap --x ssa.network --y init.N --metric rmse_late \
    --where control.method=extrande --where control.gains.10=3.06
plot choices-effort.png "$RUNS/paper_choices" --kind heatmap --x control.gains.10 --y init.N --metric switch_rate \
    --where ssa.network=pairwise --where control.method=extrande

step "Extinction without the floor: controlled Example 1, N x method"
sweep extinction sweeps/paper_choices.toml --replicates 100 --set ssa.floor=off \
    --set 'grid={"init.N"=[26,51,102,204],"control.method"=["extrande","frozen"]}' --set 'zip=[]' \
    --set name=extinction
plot extinction.png "$RUNS/extinction" --kind extinction --x init.N

step "Exploration against extinction: epsilon x N, floor off, Examples 1 and 2"
for spec in exploration exploration_ex2; do
    rm -rf "${RUNS:?}/$spec"
    t0=$(date +%s)
    "$BIN" sweep "sweeps/$spec.toml" --quiet --threads "$THREADS" --out "$RUNS/$spec"
    echo "   $spec: $(( $(date +%s) - t0 )) s" >&2
done
plot exploration-extinction.png "$RUNS/exploration" --kind extinction --x model.exploration.epsilon \
    --where control.enabled=false
plot exploration-extinction-controlled.png "$RUNS/exploration" --kind extinction --x model.exploration.epsilon \
    --where control.enabled=true
plot exploration-tracking.png "$RUNS/exploration" --kind heatmap --x model.exploration.epsilon --y init.N \
    --metric rmse_late --where control.enabled=true
plot exploration-ex2-extinction.png "$RUNS/exploration_ex2" --kind extinction --x model.exploration.epsilon \
    --where control.enabled=false
plot exploration-ex2-tracking.png "$RUNS/exploration_ex2" --kind heatmap --x model.exploration.epsilon --y init.N \
    --metric rmse_late --where control.enabled=true

step "Linear noise approximation against the SSA: variance against N"
sweep lna sweeps/lna.toml
plot lna-variance-pairwise.png "$RUNS/lna" --kind lna --where ssa.network=pairwise
plot lna-variance-triadic.png "$RUNS/lna" --kind lna --where ssa.network=triadic
plot lna-band.png "$RUNS/lna" --kind band --lna --cell 1

step "Local sensing: radius x fleet size"
sweep micro_sensing sweeps/micro_sensing.toml
plot sensing.png "$RUNS/micro_sensing" --kind heatmap --x micro.sensing_radius --y init.N

step "Dwell times: mean dwell x gain on robots under feedback"
# Without --timeseries: the figures need only the summary.
rm -rf "${RUNS:?}/dwell"
t0=$(date +%s)
"$BIN" sweep sweeps/dwell.toml --quiet --threads "$THREADS" --out "$RUNS/dwell"
echo "   dwell: $(( $(date +%s) - t0 )) s" >&2
plot dwell-tracking.png "$RUNS/dwell" --kind heatmap --x micro.dwell.mean --y control.gains.10
plot dwell-busy.png "$RUNS/dwell" --kind heatmap --x micro.dwell.mean --y control.gains.10 --metric busy_mean

step "Local estimation with memory and communication: radius x memory x rounds"
rm -rf "${RUNS:?}/memory"
t0=$(date +%s)
"$BIN" sweep sweeps/memory.toml --quiet --threads "$THREADS" --out "$RUNS/memory"
echo "   memory: $(( $(date +%s) - t0 )) s" >&2
plot memory.png "$RUNS/memory" --kind heatmap --x micro.memory --y micro.communication.rounds \
    --where micro.sensing_radius=2.0 --where micro.exclude_self=false
plot memory-sensing.png "$RUNS/memory" --kind heatmap --x micro.sensing_radius --y micro.memory \
    --where micro.communication.rounds=1 --where micro.exclude_self=false

step "Motion models against the pairwise SSA: motion x collisions x calibration"
rm -rf "${RUNS:?}/motion"
t0=$(date +%s)
"$BIN" sweep sweeps/motion.toml --quiet --threads "$THREADS" --out "$RUNS/motion"
echo "   motion: $(( $(date +%s) - t0 )) s" >&2
plot motion.png "$RUNS/motion" --kind heatmap --x micro.motion --y micro.calibration --metric ssa_peer_max_abs_z \
    --where micro.collisions=none
plot motion-elastic.png "$RUNS/motion" --kind heatmap --x micro.motion --y micro.calibration --metric ssa_peer_max_abs_z \
    --where micro.collisions=elastic
plot motion-events.png "$RUNS/motion" --kind heatmap --x micro.motion --y micro.calibration --metric events \
    --where micro.collisions=none

step "Interaction calibration and rule: consistent vs paper, crossing vs proximity"
sweep calibration sweeps/calibration.toml
plot calibration.png "$RUNS/calibration" --kind heatmap --x micro.calibration --y micro.interaction
plot calibration-fired.png "$RUNS/calibration" --kind heatmap --x micro.calibration --y micro.interaction --metric micro_fired

step "Micro against macro: the pairwise SSA beside each micro cell, against the well-mixedness diagnostic"
# Without --timeseries: the figure needs only the summary.
for ex in 2 1; do
    name=agreement
    args=()
    if [ "$ex" = 1 ]; then
        # Example 1 open loop at fractions [0.2, 0.2, 0.6], 10 units of
        # reference time (40 units of simulation time at s = 0.25).
        name=agreement_ex1
        args=(--set name=agreement_ex1 --set 'model={preset="example1"}' \
              --set 'init.fractions=[0.2,0.2,0.6]' --set t_end=10.0 --set dt_out=0.5)
    fi
    rm -rf "${RUNS:?}/$name"
    t0=$(date +%s)
    "$BIN" sweep sweeps/agreement.toml --quiet --threads "$THREADS" --out "$RUNS/$name" "${args[@]}"
    echo "   $name: $(( $(date +%s) - t0 )) s" >&2
    plot "$name.png" "$RUNS/$name" --kind agreement
done

step "References from data and feedback laws: a tide schedule, paper vs saturated law"
sweep tide sweeps/tide.toml
plot tide.png "$RUNS/tide" --kind band --cell 1
sweep laws sweeps/laws.toml
plot laws.png "$RUNS/laws" --kind heatmap --x control.law --y init.N --where control.gains.10=12.24

step "Gain design: a Pareto front of tracking against effort, and one search"
rm -rf "${RUNS:?}/tune_front" "${RUNS:?}/tune_ssa1c"
t0=$(date +%s)
"$BIN" tune sweeps/tune_ssa1c.toml --param control.gains.10=0.003:0.3 --param control.gains.20=0.003:0.3 \
    --log-scale --objective rmse_late --pareto 5 --budget 60 --threads "$THREADS" --quiet --out "$RUNS/tune_front"
"$BIN" tune sweeps/tune_ssa1c.toml --param control.gains.10=0.003:0.3 --param control.gains.20=0.003:0.3 \
    --log-scale --objective rmse_late --effort-weight 1 --budget 60 --threads "$THREADS" --quiet --out "$RUNS/tune_ssa1c"
echo "   tune: $(( $(date +%s) - t0 )) s" >&2
plot tune-front.png "$RUNS/tune_front" --kind tune
plot tune-search.png "$RUNS/tune_ssa1c" --kind tune

step "Tank replay against a simulated ensemble of the same parameters"
rm -rf "${RUNS:?}/tank"
"$BIN" replay tests/data/tank/ex1_centralized_s101.mcap --out "$RUNS/tank"
# Example 1 under feedback with the log's gains (ODE units), N = 10,
# counts [2, 4, 4], 120 s.
sweep tank_ensemble sweeps/ssa1c.toml --replicates 200 --set name=tank_ensemble \
    --set 'init.counts=[2,4,4]' --set t_end=120.0 --set dt_out=0.5 \
    --set control.gain_units=ode --set control.gains.10=2.0 --set control.gains.12=0.2 \
    --set control.gains.20=1.5 --set control.gains.21=0.4
plot tank.png "$RUNS/tank" --kind tank --ensemble "$RUNS/tank_ensemble"

step "The same run as a lab's rosbag2 bag, replayed through a topic mapping"
rm -rf "${RUNS:?}/tank_lab"
"$BIN" replay tests/data/rosbag2/ex1_lab --mapping tests/data/rosbag2/ex1_lab.toml --out "$RUNS/tank_lab"
plot tank-lab.png "$RUNS/tank_lab" --kind tank --ensemble "$RUNS/tank_ensemble"

echo "paper.sh: done in $(( $(date +%s) - START )) s; figures in $OUT/" >&2
