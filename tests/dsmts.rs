//! Validation of the general mass-action network engine
//! (`ensemble::engine::network`) against the Discrete Stochastic Model Test
//! Suite (DSMTS; Evans, Gillespie and Wilkinson), cases 001-01..07
//! (birth-death), 002-01..05 (immigration-death) and 003-01..02
//! (dimerisation). Fixtures: `../shared/fixtures/dsmts` (see its README.md).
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
//! A case passes with at most [`MAX_Z3`] points with `|Z_t| > 3`, at most
//! [`MAX_Y5`] with `|Y_t| > 5`, none with `|Z_t| > 5`, and every point with
//! `sigma_t = 0` (t = 0, boundary species) reproduced exactly by every run.
//!
//! `dsmts_fast_subset` runs in a plain `cargo test`; the suite's recommended
//! 10,000 runs per case are in the ignored `dsmts_full_10000_runs`:
//! `cargo test --release --test dsmts -- --ignored`.

use ensemble::engine::network::{Network, NetworkSpec, ReactionSpec};
use ensemble::engine::{Budget, Recorder};
use ensemble::rng::{trial_rng, trial_seed};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

/// Where the fixtures live.
const FIXTURES: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/fixtures/dsmts");

/// Every case of the fixture set.
const CASES: [&str; 14] = [
    "001-01", "001-02", "001-03", "001-04", "001-05", "001-06", "001-07", "002-01", "002-02",
    "002-03", "002-04", "002-05", "003-01", "003-02",
];

/// End of the time courses (the CSVs hold t = 0, 1, ..., T_END).
const T_END: usize = 50;

/// Allowed points with `|Z_t| > 3` per case (expected ~0.0027 per point).
const MAX_Z3: usize = 2;
/// Allowed points with `|Y_t| > 5` per case.
const MAX_Y5: usize = 2;
/// No point may have `|Z_t|` above this.
const Z_HARD: f64 = 5.0;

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
        "DSMTS fixtures not found at {} (expected shared/fixtures/dsmts next to the crate); \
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

/// Exact per-(time, species) sums of the counts and their squares.
struct Sums {
    s1: Vec<i128>,
    s2: Vec<i128>,
}

/// Run `n` trials of a case on the grid t = 0..=T_END, on all cores. The sums
/// are exact integers, so the result does not depend on the thread count.
fn simulate(case: &Case, master: u64, n: u64) -> Sums {
    let grid = Arc::new((0..=T_END).map(|t| t as f64).collect::<Vec<_>>());
    let ns = case.network.n_species();
    let cells = grid.len() * ns;
    let key = format!("dsmts-{}", case.id);
    let threads = std::thread::available_parallelism().map_or(1, |p| p.get()) as u64;
    let parts: Vec<Sums> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads)
            .map(|w| {
                let (grid, key) = (grid.clone(), key.as_str());
                scope.spawn(move || {
                    let mut rec = Recorder::new(grid, ns);
                    let mut props = Vec::new();
                    let mut sums = Sums {
                        s1: vec![0; cells],
                        s2: vec![0; cells],
                    };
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
                        for (c, &x) in rec.counts.iter().enumerate() {
                            sums.s1[c] += x as i128;
                            sums.s2[c] += (x as i128) * (x as i128);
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
    let mut total = Sums {
        s1: vec![0; cells],
        s2: vec![0; cells],
    };
    for p in parts {
        for c in 0..cells {
            total.s1[c] += p.s1[c];
            total.s2[c] += p.s2[c];
        }
    }
    total
}

/// The verdict on one case.
struct Report {
    id: &'static str,
    n: u64,
    points: usize,
    z3: usize,
    y5: usize,
    z_max: f64,
    y_max: f64,
    /// Hard failures: |Z| > Z_HARD, or a sigma = 0 point not reproduced.
    hard: usize,
    /// One line per outlier or hard failure.
    details: String,
    seconds: f64,
}

impl Report {
    fn passes(&self, check_y: bool) -> bool {
        self.hard == 0 && self.z3 <= MAX_Z3 && (!check_y || self.y5 <= MAX_Y5)
    }
}

fn run_case(id: &'static str, master: u64, n: u64) -> Report {
    assert!(n >= 2);
    let case = load_case(id);
    let start = Instant::now();
    let sums = simulate(&case, master, n);
    let seconds = start.elapsed().as_secs_f64();
    let ns = case.network.n_species();
    let mut report = Report {
        id,
        n,
        points: 0,
        z3: 0,
        y5: 0,
        z_max: 0.0,
        y_max: 0.0,
        hard: 0,
        details: String::new(),
        seconds,
    };
    let nf = n as f64;
    for (name, mu_col) in &case.mean {
        let q = case.network.species.iter().position(|s| s == name).unwrap();
        let sigma_col = &case.sd[name];
        for t in 0..=T_END {
            let (mu, sigma) = (mu_col[t], sigma_col[t]);
            let (s1, s2) = (sums.s1[t * ns + q], sums.s2[t * ns + q]);
            let mean = s1 as f64 / nf;
            // Exact: n * sum x^2 - (sum x)^2 >= 0 in integers.
            let var = (n as i128 * s2 - s1 * s1) as f64 / (nf * (nf - 1.0));
            let line = |what: &str, z: f64, y: f64| {
                format!(
                    "  {what}: case {id} t={t} species {name}: mean {mean:.5} (exact {mu:.5}), \
                     sd {:.5} (exact {sigma:.5}), Z={z:+.3}, Y={y:+.3}\n",
                    var.sqrt()
                )
            };
            if sigma == 0.0 {
                // Deterministic point (t = 0, boundary species): every run must hit it.
                if (mean - mu).abs() > 1e-9 * mu.abs().max(1.0) || var != 0.0 {
                    report.hard += 1;
                    report.details +=
                        &line("deterministic point not reproduced", f64::NAN, f64::NAN);
                }
                continue;
            }
            report.points += 1;
            let z = nf.sqrt() * (mean - mu) / sigma;
            let y = (nf / 2.0).sqrt() * (var / (sigma * sigma) - 1.0);
            report.z_max = report.z_max.max(z.abs());
            report.y_max = report.y_max.max(y.abs());
            if z.abs() > 3.0 {
                report.z3 += 1;
                if z.abs() > Z_HARD {
                    report.hard += 1;
                    report.details += &line(&format!("|Z| > {Z_HARD}"), z, y);
                } else {
                    report.details += &line("|Z| > 3", z, y);
                }
            }
            if y.abs() > 5.0 {
                report.y5 += 1;
                report.details += &line("|Y| > 5", z, y);
            }
        }
    }
    assert!(
        report.points > 0,
        "case {id}: no point with sigma > 0 was checked"
    );
    report
}

/// Run the cases, print a table, and fail with every outlier if any case fails.
fn run_suite(plan: &[(&'static str, u64)], master: u64, check_y: bool) {
    let reports: Vec<Report> = plan
        .iter()
        .map(|&(id, n)| run_case(id, master, n))
        .collect();
    let mut table = format!(
        "DSMTS (master seed {master:#x}; pass: |Z|>3 <= {MAX_Z3}, {}no |Z|>{Z_HARD}, sigma=0 points exact)\n\
         case      runs  points |Z|>3 |Y|>5  max|Z|  max|Y|  hard  seconds  verdict\n",
        if check_y { format!("|Y|>5 <= {MAX_Y5}, ") } else { "|Y| not checked, ".to_string() }
    );
    for r in &reports {
        let _ = writeln!(
            table,
            "{:<7} {:>6} {:>7} {:>5} {:>5} {:>7.3} {:>7.3} {:>5} {:>8.2}  {}",
            r.id,
            r.n,
            r.points,
            r.z3,
            r.y5,
            r.z_max,
            r.y_max,
            r.hard,
            r.seconds,
            if r.passes(check_y) { "ok" } else { "FAIL" }
        );
    }
    eprintln!("{table}");
    let failed: Vec<&Report> = reports.iter().filter(|r| !r.passes(check_y)).collect();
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

/// Every case with 2,000 runs, in a plain `cargo test`, both Z and Y.
///
/// Runtime (dev profile): 001-05 (X(0) = 10,000, ~1e5 events per run) and
/// 002-04 (Alpha = 1000, X up to ~10,000, ~1e5 events per run) dominate;
/// they run 500 times here, which still tests them at the same thresholds
/// (the statistics are normalised by sqrt(n)). All others run 2,000 times.
#[test]
fn dsmts_fast_subset() {
    let plan: Vec<(&'static str, u64)> = CASES
        .iter()
        .map(|&id| {
            (
                id,
                if matches!(id, "001-05" | "002-04") {
                    500
                } else {
                    2000
                },
            )
        })
        .collect();
    run_suite(&plan, FAST_MASTER, true);
}

/// The suite's recommended 10,000 runs per case, Z and Y:
/// `cargo test --release --test dsmts -- --ignored`.
#[test]
#[ignore = "slow: 10,000 runs per case; run with --release -- --ignored"]
fn dsmts_full_10000_runs() {
    let plan: Vec<(&'static str, u64)> = CASES.iter().map(|&id| (id, 10_000)).collect();
    run_suite(&plan, FULL_MASTER, true);
}

#[test]
#[ignore]
fn tmp_probe() {
    let id: &'static str = Box::leak(std::env::var("CASE").unwrap().into_boxed_str());
    let n: u64 = std::env::var("N").unwrap().parse().unwrap();
    for seed in 0..std::env::var("SEEDS").unwrap().parse::<u64>().unwrap() {
        let r = run_case(id, 1000 + seed, n);
        eprintln!("{id} seed {seed} n {n}: z3 {} y5 {} zmax {:.3} ymax {:.3} {:.2}s", r.z3, r.y5, r.z_max, r.y_max, r.seconds);
    }
}
