# Recipes for `just` (get it with `cargo install just` or `pip install rust-just`).
# Every recipe is a plain cargo command; CI (.ci/run) calls cargo directly.

# List the recipes.
default:
    @just --list

# The main job: the default sweep, tables in results/default/.
main:
    cargo run --release -- sweep sweeps/default.toml

# The test suite (the README's test command).
test:
    cargo test

# Slow statistical suites (DSMTS with 10,000 runs per case, ...), optimized.
test-slow:
    cargo test --release -- --ignored

# Formatting, lints and tests, as CI runs them.
ci:
    bash .ci/run

# Run one shipped sweep by name: `just sweep ssa1c`.
sweep NAME *ARGS:
    cargo run --release -- sweep sweeps/{{NAME}}.toml {{ARGS}}

# The CI smoke sweep (seconds).
smoke:
    cargo run --release -- sweep sweeps/smoke.toml --out results/smoke --resume

# The paper's figures (2a-5b), the figures of the corrections and the tank
# replay: sweeps under results/paper/runs/, figures in results/paper/
# (index: results/paper/README.md).
paper:
    bash scripts/paper.sh

# Gain design on the Fig. 3a cell (sweeps/tune_ssa1c.toml) into
# results/tune-tune_ssa1c/: `just tune --effort-weight 1`, or `just tune --pareto 5`.
tune *ARGS:
    cargo run --release -- tune sweeps/tune_ssa1c.toml --param control.gains.10=0.003:0.3 --param control.gains.20=0.003:0.3 --log-scale {{ARGS}}

# Replay a tank log (MCAP) into results/replay-<stem>/: `just replay LOG.mcap`.
replay LOG *ARGS:
    cargo run --release -- replay {{LOG}} --events {{ARGS}}

# Plot a results folder: `just plot results/ssa1c --kind band`.
plot DIR *ARGS:
    cargo run --release -- plot {{DIR}} {{ARGS}}

# Criterion benches (events/s against rebop).
bench:
    cargo bench --bench ssa

# Replay speed (MB/s, messages/s) on the fixture logs, then the Python mcap
# reader with mcap-ros2-support on the same files.
bench-replay:
    cargo bench --bench replay
    python3 -m pip install --quiet mcap mcap-ros2-support
    python3 scripts/replay_peer.py

# Fuzz the tank log reader for a bounded time (cargo-fuzz; `cargo install cargo-fuzz`).
# On a stable toolchain this runs without sanitizers (RUSTC_BOOTSTRAP=1); with
# nightly, `cd fuzz && cargo +nightly fuzz run tank_log` adds AddressSanitizer.
# The first build rebuilds every dependency with coverage (about 20 min on 2 cores).
fuzz seconds="60":
    mkdir -p fuzz/corpus/tank_log
    cp tests/data/mcap-conformance/*.mcap fuzz/corpus/tank_log/
    cd fuzz && RUSTC_BOOTSTRAP=1 cargo fuzz run tank_log --sanitizer none -- -max_total_time={{seconds}} -rss_limit_mb=512

# Peak memory of a 10^6-trial sweep of the paper-size Example 1 (needs GNU time).
memory:
    bash scripts/memory.sh

# Install the binary into ~/.cargo/bin.
install:
    cargo install --locked --path .

# Store a shipped sweep's tables as a committed baseline: `just baseline smoke`.
baseline NAME:
    cargo run --release -- baseline sweeps/{{NAME}}.toml --name {{NAME}} --force

# The statistical gate: reseeded smoke sweep against its baseline, then the exact rerun.
check:
    rm -rf target/check
    cargo run --release -- sweep sweeps/smoke.toml --seed 20261213 --out target/check/smoke-reseeded --quiet
    cargo run --release -- check --baseline results/baselines/smoke --candidate target/check/smoke-reseeded
    cargo run --release -- sweep sweeps/smoke.toml --out target/check/smoke-same --quiet
    cargo run --release -- check --baseline results/baselines/smoke --candidate target/check/smoke-same --exact
    cargo run --release -- sweep sweeps/smoke_micro.toml --seed 20261213 --out target/check/micro-reseeded --quiet
    cargo run --release -- check --baseline results/baselines/smoke_micro --candidate target/check/micro-reseeded
    cargo run --release -- sweep sweeps/smoke_micro.toml --out target/check/micro-same --quiet
    cargo run --release -- check --baseline results/baselines/smoke_micro --candidate target/check/micro-same --exact
    cargo run --release -- replay tests/data/tank/ex1_centralized_s101.mcap tests/data/tank/ex1_distributed_s102.mcap --events --out target/check/tank --quiet
    cargo run --release -- check --baseline results/baselines/tank --candidate target/check/tank --exact

# False alarms of the gate: 100 reseeded smoke candidates at alpha = 0.01.
false-alarms:
    cargo test --release --test main -- --ignored --nocapture check::

# Slurm end to end on a local single-node cluster (root; installs Debian's Slurm).
slurm-test:
    cargo build
    bash scripts/slurm-ci.sh target/debug/ensemble
