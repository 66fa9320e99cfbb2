//! Validation of the general mass-action network engine
//! (`ensemble::engine::network`) against the Discrete Stochastic Model Test
//! Suite (DSMTS; Evans, Gillespie and Wilkinson), cases 001-01..07
//! (birth-death), 002-01..05 (immigration-death) and 003-01..02
//! (dimerisation). Fixtures: `tests/data/dsmts` (see its README.md).
//!
//! Each `.mod` file (SBML shorthand) is parsed here into a [`NetworkSpec`]:
//! the rate law of a reaction must be a product of parameters, numbers and
//! species falling factors `S`, `(S-1)`, `(S-2)` (divided by numbers), so that
//! it is exactly `c * prod_s C(n_s, k_s)` for the engine's rate constant `c`.
//! Anything else panics, so a misparsed file cannot pass silently.
//!
//! For n independent runs, at every t = 1..50 and for every species with
//! exact mean `mu_t` and sd `sigma_t > 0` (from the CSV files), the suite's
//! statistics are
//!   `Z_t = sqrt(n) (mean_t - mu_t) / sigma_t` and
//!   `Y_t = sqrt(n / 2) (S_t^2 / sigma_t^2 - 1)`.
//! Every point with `sigma_t = 0` (t = 0, boundary species) must be
//! reproduced exactly by every run.
//!
//! The pass rule, per case (all counts are printed in a table):
//! - no `|Z_t| > 5` anywhere ([`Z_HARD`]);
//! - at most [`MAX_Z3`] *excursions* of `|Z_t| > 3`, where an excursion is a
//!   stretch of times in which the largest `|Z_t|` over the species exceeds 3
//!   and has not yet fallen back below 2. The time course of one run is
//!   strongly autocorrelated (and P, P2 in 003-0x are exactly dependent), so
//!   one chance fluctuation of the ensemble mean shows as a cluster of
//!   neighbouring outliers: counting *points*, as a 0.0027-per-point
//!   independence argument would, failed a correct engine in 10 of 30 suite
//!   runs at n = 10,000 (e.g. 18 points |Z| > 3 in one run of 001-04 at
//!   n = 2000); counting excursions failed none of 360 case runs;
//! - the variance test uses `Ya_t = Y_t / sqrt((k_t - 1) / 2)`, with `k_t`
//!   the sample kurtosis: `Y_t` has null sd `sqrt((k_t - 1) / 2)`, which is 1
//!   only for normal data. In 001-03 (`Lambda = 1, Mu = 1.1`, mostly extinct
//!   by t = 50) the kurtosis reaches ~170, the raw `|Y_t|` reached 15 for a
//!   correct engine and the raw rule failed half of 30 runs; `|Ya_t|` stayed
//!   below 4 in all of them. Pass: no `|Ya_t| > 7` ([`YA_HARD`]) and at most
//!   [`MAX_Y5`] excursions of `|Ya_t| > 5` (ending below 3).
//!
//! Sensitivity at n = 10,000 (three seeds each): a 1% error in either rate
//! constant of 001-01 or 002-02, or in k1 of 003-01/003-02, gives max `|Z_t|`
//! 5 to 16 (a failure); a 2% error in Lambda or Mu gives 20 to 32. The
//! dissociation constant k2 of 003-0x is weakly identified: 1% gives 2 to 5,
//! a 2% decrease 4.7 to 9.4. A missing combinatorial factor 1/2 in
//! `2P -> P2` gives `|Z_t|` ~ 300.
//!
//! `dsmts_fast_subset` runs in a plain `cargo test`; the suite's recommended
//! 10,000 runs per case are in the ignored `dsmts_full_10000_runs`:
//! `cargo test --release --test main -- --ignored dsmts::`.

use ensemble::engine::network::{Network, NetworkSpec, ReactionSpec};
use ensemble::engine::{Budget, Recorder};
use ensemble::rng::{trial_rng, trial_seed};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

/// Where the fixtures live.
const FIXTURES: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/dsmts");

/// Every case of the fixture set.
const CASES: [&str; 14] = [
    "001-01", "001-02", "001-03", "001-04", "001-05", "001-06", "001-07", "002-01", "002-02",
    "002-03", "002-04", "002-05", "003-01", "003-02",
];

/// End of the time courses (the CSVs hold t = 0, 1, ..., T_END).
const T_END: usize = 50;

/// Allowed excursions of `|Z_t| > 3` per case.
const MAX_Z3: usize = 2;
/// No point may have `|Z_t|` above this.
const Z_HARD: f64 = 5.0;
/// Allowed excursions of `|Ya_t| > 5` per case.
const MAX_Y5: usize = 2;
/// No point may have `|Ya_t|` above this.
const YA_HARD: f64 = 7.0;

/// Master seeds (fixed; the two tests use independent streams).
const FAST_MASTER: u64 = 0x0D53_7500_0000_0001;
const FULL_MASTER: u64 = 0x0D53_7500_0000_2710;

// ---------------------------------------------------------------------------
// The `.mod` shorthand.
// ---------------------------------------------------------------------------

/// The section of a `.mod` file being read.
#[derive(Clone, Copy, PartialEq)]
enum Section {
    Header,
    Compartments,
    Species,
    Parameters,
    Reactions,
}

/// One reaction as written: stoichiometry lines and rate law.
struct RawReaction {
    name: String,
    reactants: BTreeMap<String, u32>,
    products: BTreeMap<String, u32>,
    rate_law: Option<String>,
}

fn parse_number(s: &str, what: &str, file: &str) -> f64 {
    s.trim()
        .parse::<f64>()
        .unwrap_or_else(|e| panic!("{file}: cannot read {what} `{s}` as a number: {e}"))
}

/// `Name=value` (a parameter, or a local parameter of a rate law).
fn parse_assignment(s: &str, file: &str) -> (String, f64) {
    let (name, value) = s
        .split_once('=')
        .unwrap_or_else(|| panic!("{file}: expected `name=value`, found `{s}`"));
    let name = name.trim();
    assert!(
        is_ident(name),
        "{file}: bad parameter name `{name}` in `{s}`"
    );
    (
        name.to_string(),
        parse_number(value, &format!("the value of `{name}`"), file),
    )
}

fn is_ident(s: &str) -> bool {
    let mut c = s.chars();
    matches!(c.next(), Some(ch) if ch.is_ascii_alphabetic() || ch == '_')
        && c.all(|ch| ch.is_ascii_alphanumeric() || ch == '_')
}

/// One side of a reaction line: `2X + Y`, or nothing.
fn parse_side(side: &str, species: &[String], file: &str, line: &str) -> BTreeMap<String, u32> {
    let mut out = BTreeMap::new();
    for term in side.split('+').map(str::trim).filter(|t| !t.is_empty()) {
        let digits = term.chars().take_while(char::is_ascii_digit).count();
        let (k, name) = term.split_at(digits);
        let name = name.trim();
        let k: u32 = if k.is_empty() {
            1
        } else {
            k.parse()
                .unwrap_or_else(|e| panic!("{file}: bad stoichiometry in `{line}`: {e}"))
        };
        assert!(
            species.iter().any(|s| s == name),
            "{file}: unknown species `{name}` in reaction `{line}`"
        );
        *out.entry(name.to_string()).or_insert(0) += k;
    }
    out
}

/// Parse a `.mod` file of the DSMTS subset into an engine spec.
fn parse_mod(text: &str, file: &str) -> NetworkSpec {
    let mut section = Section::Header;
    let mut species: Vec<String> = Vec::new();
    let mut initial = BTreeMap::new();
    let mut constant = Vec::new();
    let mut params: BTreeMap<String, f64> = BTreeMap::new();
    let mut raw: Vec<RawReaction> = Vec::new();
    for line in text.lines().map(str::trim).filter(|l| !l.is_empty()) {
        if let Some(head) = line.strip_prefix('@') {
            if head.starts_with("model:") {
                section = Section::Header;
            } else if let Some(name) = head.strip_prefix("r=") {
                assert!(
                    section == Section::Reactions,
                    "{file}: `{line}` outside @reactions"
                );
                let name = name.split_whitespace().next().unwrap_or("").to_string();
                raw.push(RawReaction {
                    name,
                    reactants: BTreeMap::new(),
                    products: BTreeMap::new(),
                    rate_law: None,
                });
            } else {
                section = match head {
                    "compartments" => Section::Compartments,
                    "species" => Section::Species,
                    "parameters" => Section::Parameters,
                    "reactions" => Section::Reactions,
                    _ => panic!(
                        "{file}: section or directive `{line}` is not supported by this parser"
                    ),
                };
            }
            continue;
        }
        match section {
            Section::Header | Section::Compartments => {}
            Section::Species => {
                // `Cell:X=100 s` (items) or `Cell:X=100 sb` (items, boundary).
                let mut words = line.split_whitespace();
                let decl = words.next().unwrap();
                let flags: Vec<&str> = words.collect();
                let decl = decl.split_once(':').map_or(decl, |(_, s)| s);
                let (name, value) = parse_assignment(decl, file);
                let boundary = match flags.as_slice() {
                    ["s"] => false,
                    ["sb"] => true,
                    _ => panic!(
                        "{file}: species line `{line}`: only amounts in items (`s` or `sb`) are supported"
                    ),
                };
                assert!(
                    value >= 0.0 && value.fract() == 0.0,
                    "{file}: initial amount of `{name}` is not a non-negative integer: {value}"
                );
                assert!(
                    !species.contains(&name),
                    "{file}: species `{name}` declared twice"
                );
                if boundary {
                    constant.push(name.clone());
                }
                initial.insert(name.clone(), value as i64);
                species.push(name);
            }
            Section::Parameters => {
                let (name, value) = parse_assignment(line, file);
                assert!(
                    params.insert(name.clone(), value).is_none(),
                    "{file}: parameter `{name}` twice"
                );
            }
            Section::Reactions => {
                let r = raw
                    .last_mut()
                    .unwrap_or_else(|| panic!("{file}: `{line}` before any `@r=`"));
                if let Some((lhs, rhs)) = line.split_once("->") {
                    assert!(
                        r.reactants.is_empty() && r.products.is_empty() && r.rate_law.is_none(),
                        "{file}: reaction `{}` has a second equation `{line}`",
                        r.name
                    );
                    r.reactants = parse_side(lhs, &species, file, line);
                    r.products = parse_side(rhs, &species, file, line);
                } else if r.rate_law.is_none() {
                    r.rate_law = Some(line.to_string());
                } else {
                    panic!("{file}: reaction `{}` has an extra line `{line}`", r.name);
                }
            }
        }
    }
    assert!(!species.is_empty(), "{file}: no species");
    assert!(!raw.is_empty(), "{file}: no reactions");
    let reaction = raw
        .iter()
        .map(|r| to_engine_reaction(r, &species, &constant, &params, file))
        .collect();
    NetworkSpec {
        species,
        initial,
        constant,
        floor: None,
        reaction,
    }
}

#[derive(Debug, Clone, PartialEq)]
enum Token {
    Ident(String),
    Num(f64),
    Star,
    Slash,
    Minus,
    LParen,
    RParen,
}

fn tokenize(expr: &str, file: &str) -> Vec<Token> {
    let mut out = Vec::new();
    let chars: Vec<char> = expr.chars().collect();
    let mut i = 0;
    while i < chars.len() {
        let c = chars[i];
        if c.is_whitespace() {
            i += 1;
            continue;
        }
        let single = match c {
            '*' => Some(Token::Star),
            '/' => Some(Token::Slash),
            '-' => Some(Token::Minus),
            '(' => Some(Token::LParen),
            ')' => Some(Token::RParen),
            _ => None,
        };
        if let Some(t) = single {
            out.push(t);
            i += 1;
        } else if c.is_ascii_alphabetic() || c == '_' {
            let j = (i..chars.len())
                .find(|&j| !(chars[j].is_ascii_alphanumeric() || chars[j] == '_'))
                .unwrap_or(chars.len());
            out.push(Token::Ident(chars[i..j].iter().collect()));
            i = j;
        } else if c.is_ascii_digit() || c == '.' {
            let j = (i..chars.len())
                .find(|&j| !(chars[j].is_ascii_digit() || chars[j] == '.'))
                .unwrap_or(chars.len());
            let s: String = chars[i..j].iter().collect();
            out.push(Token::Num(parse_number(&s, "a number in a rate law", file)));
            i = j;
        } else {
            panic!("{file}: rate law `{expr}`: unexpected character `{c}`");
        }
    }
    out
}

/// Turn a reaction as written into an engine reaction.
///
/// The rate law is authoritative for the propensity: the engine's reactants
/// are the species of the rate law, with order = number of falling factors.
/// A non-boundary species must appear in the rate law with exactly its
/// stoichiometry on the left-hand side (mass action); a boundary species may
/// be absent from the rate law (002-05 writes `Source -> X` with rate
/// `Alpha` and a boundary `Source` of amount 0: the propensity is `Alpha`).
fn to_engine_reaction(
    r: &RawReaction,
    species: &[String],
    constant: &[String],
    params: &BTreeMap<String, f64>,
    file: &str,
) -> ReactionSpec {
    let law = r
        .rate_law
        .as_deref()
        .unwrap_or_else(|| panic!("{file}: reaction `{}` has no rate law", r.name));
    let (expr, locals) = law.split_once(':').unwrap_or((law, ""));
    let mut scope = params.clone();
    for assignment in locals.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let (name, value) = parse_assignment(assignment, file);
        scope.insert(name, value); // a local parameter overrides the global one
    }
    let bad = |why: &str| -> ! {
        panic!(
            "{file}: reaction `{}`: rate law `{law}` is not a product of parameters and \
             species falling factors S, (S-1), (S-2) divided by numbers: {why}",
            r.name
        )
    };
    let tokens = tokenize(expr, file);
    let mut coefficient = 1.0;
    let mut offsets: BTreeMap<String, Vec<u32>> = BTreeMap::new();
    let mut i = 0;
    let mut divide = false;
    let mut expect_factor = true;
    while i < tokens.len() {
        if !expect_factor {
            match tokens[i] {
                Token::Star => divide = false,
                Token::Slash => divide = true,
                _ => bad("expected `*` or `/`"),
            }
            expect_factor = true;
            i += 1;
            continue;
        }
        match &tokens[i] {
            Token::Num(v) => {
                if divide {
                    coefficient /= v;
                } else {
                    coefficient *= v;
                }
                i += 1;
            }
            _ if divide => bad("only numbers may follow `/`"),
            Token::Ident(name) => {
                if let Some(&v) = scope.get(name) {
                    coefficient *= v;
                } else if species.contains(name) {
                    offsets.entry(name.clone()).or_default().push(0);
                } else {
                    bad(&format!("`{name}` is neither a parameter nor a species"));
                }
                i += 1;
            }
            Token::LParen => match tokens.get(i + 1..i + 5) {
                Some([Token::Ident(name), Token::Minus, Token::Num(j), Token::RParen])
                    if species.contains(name) && j.fract() == 0.0 && *j >= 1.0 =>
                {
                    offsets.entry(name.clone()).or_default().push(*j as u32);
                    i += 5;
                }
                _ => bad("a parenthesis must be `(S-j)` for a species S and an integer j >= 1"),
            },
            _ => bad("expected a factor"),
        }
        expect_factor = false;
    }
    if expect_factor {
        bad("the rate law is empty or ends with an operator");
    }
    // Species orders, and the combinatorial factors the engine applies itself.
    let mut reactants = BTreeMap::new();
    for (name, mut offs) in offsets {
        offs.sort_unstable();
        let k = offs.len() as u32;
        if offs != (0..k).collect::<Vec<_>>() {
            bad(&format!(
                "the factors of `{name}` are not S (S-1) ... (S-k+1)"
            ));
        }
        coefficient *= (1..=k).product::<u32>() as f64;
        reactants.insert(name, k);
    }
    // Consistency with the stoichiometry line, and the net change.
    let mut products = BTreeMap::new();
    for name in species {
        let written = r.reactants.get(name).copied().unwrap_or(0);
        let order = reactants.get(name).copied().unwrap_or(0);
        let made = r.products.get(name).copied().unwrap_or(0);
        let out = if constant.contains(name) {
            order // a boundary species never changes
        } else {
            assert_eq!(
                order, written,
                "{file}: reaction `{}`: species `{name}` has order {order} in the rate law \
                 `{law}` but stoichiometry {written} on the left-hand side (not mass action)",
                r.name
            );
            made
        };
        if out > 0 {
            products.insert(name.clone(), out);
        }
    }
    assert!(
        coefficient.is_finite() && coefficient >= 0.0,
        "{file}: reaction `{}`: rate constant {coefficient} from `{law}`",
        r.name
    );
    ReactionSpec {
        name: Some(r.name.clone()),
        reactants,
        products,
        rate: coefficient,
    }
}

// ---------------------------------------------------------------------------
// Fixtures.
// ---------------------------------------------------------------------------

/// A table `time,A,B,...` with rows t = 0..=T_END: columns by species name.
fn read_csv(path: &PathBuf) -> BTreeMap<String, Vec<f64>> {
    let text = std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("cannot read DSMTS fixture {}: {e}", path.display()));
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let header: Vec<String> = lines
        .next()
        .unwrap_or_else(|| panic!("{}: empty file", path.display()))
        .split(',')
        .map(|s| s.trim().to_string())
        .collect();
    assert!(
        header.len() >= 2 && header[0].eq_ignore_ascii_case("time"),
        "{}: header `{}` is not `time,species...`",
        path.display(),
        header.join(",")
    );
    let mut columns: Vec<Vec<f64>> = vec![Vec::new(); header.len() - 1];
    for (row, line) in lines.enumerate() {
        let cells: Vec<f64> = line
            .split(',')
            .map(|s| parse_number(s, "a CSV cell", &path.display().to_string()))
            .collect();
        assert_eq!(
            cells.len(),
            header.len(),
            "{}: row `{line}` has the wrong width",
            path.display()
        );
        assert_eq!(
            cells[0],
            row as f64,
            "{}: row {row} has time {}",
            path.display(),
            cells[0]
        );
        for (c, v) in columns.iter_mut().zip(&cells[1..]) {
            c.push(*v);
        }
    }
    assert_eq!(
        columns[0].len(),
        T_END + 1,
        "{}: expected t = 0..={T_END}",
        path.display()
    );
    header[1..].iter().cloned().zip(columns).collect()
}

/// One DSMTS case: its network and the exact moments.
struct Case {
    id: &'static str,
    network: Network,
    mean: BTreeMap<String, Vec<f64>>,
    sd: BTreeMap<String, Vec<f64>>,
}

fn load_case(id: &'static str) -> Case {
    let dir = PathBuf::from(FIXTURES);
    assert!(
        dir.is_dir(),
        "DSMTS fixtures not found at {} (expected tests/data/dsmts in the repository); \
         this test must not pass without them",
        dir.display()
    );
    let stem = format!("dsmts-{id}");
    let mod_path = dir.join(format!("{stem}.mod"));
    let text = std::fs::read_to_string(&mod_path)
        .unwrap_or_else(|e| panic!("cannot read DSMTS model {}: {e}", mod_path.display()));
    let spec = parse_mod(&text, &mod_path.display().to_string());
    let network = Network::from_spec(&spec)
        .unwrap_or_else(|e| panic!("{stem}: the engine rejects the parsed spec {spec:?}: {e}"));
    let mean = read_csv(&dir.join(format!("{stem}-mean.csv")));
    let sd = read_csv(&dir.join(format!("{stem}-sd.csv")));
    assert_eq!(
        mean.keys().collect::<Vec<_>>(),
        sd.keys().collect::<Vec<_>>(),
        "{stem}: mean and sd files have different species"
    );
    for name in mean.keys() {
        assert!(
            network.species.contains(name),
            "{stem}: CSV species `{name}` is not in the model"
        );
    }
    Case {
        id,
        network,
        mean,
        sd,
    }
}

// ---------------------------------------------------------------------------
// Simulation and statistics.
// ---------------------------------------------------------------------------

/// Exact per-(time, species) power sums of `d = count - shift`, `d^1..d^4`,
/// where `shift` is the exact mean rounded (keeps the f64 moments accurate).
struct Sums {
    shift: Vec<i64>,
    s: Vec<[i128; 4]>,
}

/// Run `n` trials of a case on the grid t = 0..=T_END, on all cores. The sums
/// are exact integers, so the result does not depend on the thread count.
fn simulate(case: &Case, master: u64, n: u64) -> Sums {
    let grid = Arc::new((0..=T_END).map(|t| t as f64).collect::<Vec<_>>());
    let ns = case.network.n_species();
    let mut shift = vec![0i64; grid.len() * ns];
    for (q, name) in case.network.species.iter().enumerate() {
        if let Some(mu) = case.mean.get(name) {
            for t in 0..=T_END {
                shift[t * ns + q] = mu[t].round() as i64;
            }
        }
    }
    let key = format!("dsmts-{}", case.id);
    let threads = std::thread::available_parallelism().map_or(1, |p| p.get()) as u64;
    let parts: Vec<Vec<[i128; 4]>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads)
            .map(|w| {
                let (grid, key, shift) = (grid.clone(), key.as_str(), &shift);
                scope.spawn(move || {
                    let mut rec = Recorder::new(grid, ns);
                    let mut props = Vec::new();
                    let mut sums = vec![[0i128; 4]; shift.len()];
                    let budget = Budget {
                        max_events: u64::MAX,
                        wall_s: None,
                    };
                    for rep in (w..n).step_by(threads as usize) {
                        let mut rng = trial_rng(trial_seed(master, key, rep));
                        let out = case.network.simulate(
                            T_END as f64,
                            budget,
                            &mut rng,
                            &mut rec,
                            &mut props,
                        );
                        assert!(
                            !out.stop.failed(),
                            "{key} replicate {rep}: trial failed: {:?}",
                            out.stop
                        );
                        assert_eq!(
                            rec.recorded(),
                            rec.len(),
                            "{key} replicate {rep}: grid not filled"
                        );
                        for ((acc, &x), &x0) in sums.iter_mut().zip(&rec.counts).zip(shift) {
                            let d = (x - x0) as i128;
                            let d2 = d * d;
                            acc[0] += d;
                            acc[1] += d2;
                            acc[2] += d2 * d;
                            acc[3] += d2 * d2;
                        }
                    }
                    sums
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("simulation thread panicked"))
            .collect()
    });
    let mut s = vec![[0i128; 4]; shift.len()];
    for p in parts {
        for (acc, v) in s.iter_mut().zip(p) {
            for k in 0..4 {
                acc[k] += v[k];
            }
        }
    }
    Sums { shift, s }
}

/// The statistics at one point (t, species) with sigma > 0.
#[derive(Clone, Copy)]
struct Point {
    t: usize,
    mean: f64,
    sd: f64,
    mu: f64,
    sigma: f64,
    /// The sample kurtosis m4 / m2^2.
    kurtosis: f64,
    z: f64,
    y: f64,
    /// `y` divided by its null sd for the sample kurtosis, sqrt((kurtosis - 1) / 2).
    y_adj: f64,
}

/// Excursions of a case's series `m_t` (the largest |statistic| over the
/// species at time t) above `high`: one excursion lasts until `m_t` falls
/// back below `low`, so one slow fluctuation of the ensemble mean, seen at
/// many neighbouring times and in dependent species (P and P2 = (P(0) - P)/2),
/// counts once.
fn excursions(m: &[f64], high: f64, low: f64) -> usize {
    let (mut count, mut inside) = (0, false);
    for &v in m {
        if !inside && v > high {
            count += 1;
            inside = true;
        } else if inside && v < low {
            inside = false;
        }
    }
    count
}

/// The verdict on one case.
struct Report {
    id: &'static str,
    n: u64,
    points: usize,
    z3: usize,
    z3_exc: usize,
    y5: usize,
    y5_exc: usize,
    ya5: usize,
    ya5_exc: usize,
    z_max: f64,
    y_max: f64,
    ya_max: f64,
    kurtosis_max: f64,
    /// Points with sigma = 0 not reproduced exactly.
    exact_fail: usize,
    /// One line per outlier.
    details: String,
    seconds: f64,
}

fn run_case(id: &'static str, master: u64, n: u64) -> Report {
    assert!(n >= 2);
    let case = load_case(id);
    let start = Instant::now();
    let sums = simulate(&case, master, n);
    let seconds = start.elapsed().as_secs_f64();
    let ns = case.network.n_species();
    let nf = n as f64;
    let mut details = String::new();
    let mut exact_fail = 0;
    let mut series: Vec<(String, Vec<Point>)> = Vec::new();
    for (name, mu_col) in &case.mean {
        let q = case.network.species.iter().position(|s| s == name).unwrap();
        let mut points = Vec::new();
        for (t, (&mu, &sigma)) in mu_col.iter().zip(&case.sd[name]).enumerate() {
            let c = t * ns + q;
            let [s1, s2, s3, s4] = sums.s[c];
            let a = s1 as f64 / nf;
            let mean = sums.shift[c] as f64 + a;
            // Exact: n * sum d^2 - (sum d)^2 >= 0 in integers.
            let var = (n as i128 * s2 - s1 * s1) as f64 / (nf * (nf - 1.0));
            let m2 = var * (nf - 1.0) / nf;
            let m4 = s4 as f64 / nf - 4.0 * a * s3 as f64 / nf + 6.0 * a * a * s2 as f64 / nf
                - 3.0 * a.powi(4);
            if sigma == 0.0 {
                // Deterministic point (t = 0, boundary species): every run must hit it.
                if (mean - mu).abs() > 1e-9 * mu.abs().max(1.0) || var != 0.0 {
                    exact_fail += 1;
                    let _ = writeln!(
                        details,
                        "  exact point not reproduced: case {id} t={t} species {name}: mean {mean} \
                         (exact {mu}), sd {} (exact 0)",
                        var.sqrt()
                    );
                }
                continue;
            }
            let kurtosis = if m2 > 0.0 { m4 / (m2 * m2) } else { f64::NAN };
            let z = nf.sqrt() * (mean - mu) / sigma;
            let y = (nf / 2.0).sqrt() * (var / (sigma * sigma) - 1.0);
            let y_adj = if kurtosis > 1.0 {
                y / ((kurtosis - 1.0) / 2.0).sqrt()
            } else {
                y
            };
            points.push(Point {
                t,
                mean,
                sd: var.sqrt(),
                mu,
                sigma,
                kurtosis,
                z,
                y,
                y_adj,
            });
        }
        series.push((name.clone(), points));
    }
    let all = || {
        series
            .iter()
            .flat_map(|(name, p)| p.iter().map(move |p| (name, p)))
    };
    let count = |f: &dyn Fn(&Point) -> bool| all().filter(|(_, p)| f(p)).count();
    let max = |f: &dyn Fn(&Point) -> f64| all().map(|(_, p)| f(p)).fold(0.0, f64::max);
    let per_time = |f: &dyn Fn(&Point) -> f64| -> Vec<f64> {
        let mut m = vec![0.0f64; T_END + 1];
        for (_, p) in all() {
            m[p.t] = m[p.t].max(f(p));
        }
        m
    };
    for (name, p) in all() {
        if p.z.abs() > 3.0 || p.y.abs() > 5.0 || p.y_adj.abs() > 5.0 {
            let _ = writeln!(
                details,
                "  case {id} t={} species {name}: mean {:.5} (exact {:.5}), sd {:.5} (exact {:.5}), \
                 Z={:+.3}, Y={:+.3}, kurtosis {:.2}, Y/sqrt((kurtosis-1)/2)={:+.3}",
                p.t, p.mean, p.mu, p.sd, p.sigma, p.z, p.y, p.kurtosis, p.y_adj
            );
        }
    }
    let points = all().count();
    assert!(points > 0, "case {id}: no point with sigma > 0 was checked");
    Report {
        id,
        n,
        points,
        z3: count(&|p| p.z.abs() > 3.0),
        z3_exc: excursions(&per_time(&|p| p.z.abs()), 3.0, 2.0),
        y5: count(&|p| p.y.abs() > 5.0),
        y5_exc: excursions(&per_time(&|p| p.y.abs()), 5.0, 3.0),
        ya5: count(&|p| p.y_adj.abs() > 5.0),
        ya5_exc: excursions(&per_time(&|p| p.y_adj.abs()), 5.0, 3.0),
        z_max: max(&|p| p.z.abs()),
        y_max: max(&|p| p.y.abs()),
        ya_max: max(&|p| p.y_adj.abs()),
        kurtosis_max: max(&|p| p.kurtosis),
        exact_fail,
        details,
        seconds,
    }
}

impl Report {
    fn passes(&self) -> bool {
        self.exact_fail == 0
            && self.z_max <= Z_HARD
            && self.z3_exc <= MAX_Z3
            && self.ya_max <= YA_HARD
            && self.ya5_exc <= MAX_Y5
    }
}

/// Run the cases, print a table, and fail with every outlier if any case fails.
fn run_suite(plan: &[(&'static str, u64)], master: u64) {
    let reports: Vec<Report> = plan
        .iter()
        .map(|&(id, n)| run_case(id, master, n))
        .collect();
    let mut table = format!(
        "DSMTS, master seed {master:#x}. Pass: every sigma = 0 point exact, \
         no |Z| > {Z_HARD}, at most {MAX_Z3} excursions of |Z| > 3, \
         no |Ya| > {YA_HARD}, at most {MAX_Y5} excursions of |Ya| > 5.\n\
         Counts are points/excursions; Ya = Y / sqrt((kurtosis - 1) / 2); raw Y is not judged.\n\
         case      runs points    |Z|>3    |Y|>5   |Ya|>5  max|Z|  max|Y| max|Ya| max kurt  seconds  verdict\n"
    );
    for r in &reports {
        let _ = writeln!(
            table,
            "{:<7} {:>6} {:>6} {:>5}/{:<2} {:>5}/{:<2} {:>5}/{:<2} {:>7.3} {:>7.3} {:>7.3} {:>8.1} {:>8.2}  {}",
            r.id,
            r.n,
            r.points,
            r.z3,
            r.z3_exc,
            r.y5,
            r.y5_exc,
            r.ya5,
            r.ya5_exc,
            r.z_max,
            r.y_max,
            r.ya_max,
            r.kurtosis_max,
            r.seconds,
            if r.passes() { "ok" } else { "FAIL" }
        );
    }
    eprintln!("{table}");
    let failed: Vec<&Report> = reports.iter().filter(|r| !r.passes()).collect();
    assert!(
        failed.is_empty(),
        "DSMTS cases failed: {}\n{table}\n{}",
        failed.iter().map(|r| r.id).collect::<Vec<_>>().join(", "),
        failed
            .iter()
            .map(|r| format!("case {}:\n{}", r.id, r.details))
            .collect::<String>()
    );
}

// ---------------------------------------------------------------------------
// Tests.
// ---------------------------------------------------------------------------

/// Every `.mod` file parses to the rate constants and stoichiometries intended.
#[test]
fn dsmts_models_parse() {
    let spec = |id: &str| -> NetworkSpec {
        let path = PathBuf::from(FIXTURES).join(format!("dsmts-{id}.mod"));
        let text = std::fs::read_to_string(&path)
            .unwrap_or_else(|e| panic!("cannot read DSMTS model {}: {e}", path.display()));
        parse_mod(&text, id)
    };
    let rates = |id: &str| -> Vec<f64> { spec(id).reaction.iter().map(|r| r.rate).collect() };
    for id in CASES {
        assert_eq!(load_case(id).network.n_reactions(), 2, "case {id}");
    }
    assert_eq!(rates("001-01"), [0.1, 0.11]);
    assert_eq!(rates("001-02"), [0.1, 0.11]); // local parameters only
    assert_eq!(rates("001-03"), [1.0, 1.1]);
    assert_eq!(rates("002-03"), [5.0, 0.1]); // local Alpha=5 overrides global 10
    assert_eq!(rates("002-04"), [1000.0, 0.1]);
    assert_eq!(rates("003-01"), [0.001, 0.01]); // k1*P*(P-1)/2 is k1 * C(P, 2)
    let dimer = spec("003-01");
    assert_eq!(
        dimer.reaction[0].reactants,
        BTreeMap::from([("P".to_string(), 2)])
    );
    assert_eq!(
        dimer.reaction[0].products,
        BTreeMap::from([("P2".to_string(), 1)])
    );
    assert_eq!(
        dimer.reaction[1].products,
        BTreeMap::from([("P".to_string(), 2)])
    );
    let boundary = spec("002-05");
    assert_eq!(boundary.constant, ["Source", "Sink"]);
    assert!(
        boundary.reaction[0].reactants.is_empty(),
        "the rate law `Alpha` has no species"
    );
}

/// A rate law that is not of mass-action product form must be refused.
#[test]
#[should_panic(expected = "not a product of parameters")]
fn dsmts_parser_rejects_non_mass_action() {
    let text = "@model:3.1.1=Bad\n@species\n Cell:X=1 s\n@parameters\n k=1\n\
                @reactions\n@r=Square\n X ->\n k*X*X\n";
    parse_mod(text, "bad.mod");
}

/// Runs per case in `dsmts_fast_subset`.
///
/// 001-05 (X(0) = 10,000) and 002-04 (Alpha = 1000, X rising to ~10,000)
/// take ~1e5 events per run, ~2 ms per run in the dev profile: at 2,000 runs
/// they alone would take ~7 s of the test, so they run 500 times (the same
/// thresholds apply, since Z and Y are normalised by sqrt(n)); the others,
/// at most ~3e3 events per run, run 2,000 times (~1 s for all twelve).
fn fast_runs(id: &str) -> u64 {
    if matches!(id, "001-05" | "002-04") {
        500
    } else {
        2000
    }
}

/// Every case, Z and Y, in a plain `cargo test` (a few seconds).
#[test]
fn dsmts_fast_subset() {
    let plan: Vec<(&'static str, u64)> = CASES.iter().map(|&id| (id, fast_runs(id))).collect();
    run_suite(&plan, FAST_MASTER);
}

/// The suite's recommended 10,000 runs per case, Z and Y:
/// `cargo test --release --test main -- --ignored dsmts::`.
#[test]
#[ignore = "slow: 10,000 runs per case; run with --release -- --ignored"]
fn dsmts_full_10000_runs() {
    let plan: Vec<(&'static str, u64)> = CASES.iter().map(|&id| (id, 10_000)).collect();
    run_suite(&plan, FULL_MASTER);
}
