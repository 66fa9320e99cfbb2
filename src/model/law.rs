//! Feedback laws given as formulas (MODEL.md §12.2): `K^c_ij` as a formula in
//! t, the fractions Y, the reference Y*, the counts n, N and the entry's gain
//! G, parsed once with exmex and evaluated in f64; and the same formula in
//! interval arithmetic, for Extrande's bound over a window (Y fixed, t and
//! Y* in their window bounds).
//!
//! The interval evaluator is exmex's parser over [`Interval`], a data type
//! with its own operator factory ([`IntervalOps`]): the operators whose range
//! over an interval is known in closed form. A formula with any other
//! operator parses in f64 but has no interval form: Extrande cannot bound
//! it, and the spec refuses it.

use crate::error::{Error, Result};
use exmex::{BinOp, Express, FlatEx, MakeOperators, Operator};
use std::f64::consts::{E, PI, TAU};
use std::str::FromStr;

/// A closed interval `[lo, hi]` of reals (`lo <= hi`; infinite ends allowed).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Interval {
    /// Lower end.
    pub lo: f64,
    /// Upper end.
    pub hi: f64,
}

impl Interval {
    /// `[lo, hi]`; an end that is NaN makes the whole line.
    pub fn new(lo: f64, hi: f64) -> Interval {
        if lo.is_nan() || hi.is_nan() {
            return Interval::ENTIRE;
        }
        Interval {
            lo: lo.min(hi),
            hi: lo.max(hi),
        }
    }
    /// The point `[v, v]`.
    pub fn point(v: f64) -> Interval {
        Interval::new(v, v)
    }
    /// The whole real line.
    pub const ENTIRE: Interval = Interval {
        lo: f64::NEG_INFINITY,
        hi: f64::INFINITY,
    };
    /// The largest `|x|` over the interval.
    pub fn mag(self) -> f64 {
        self.lo.abs().max(self.hi.abs())
    }
    /// Whether both ends are finite.
    pub fn is_bounded(self) -> bool {
        self.lo.is_finite() && self.hi.is_finite()
    }
    fn contains(self, v: f64) -> bool {
        self.lo <= v && v <= self.hi
    }
    fn hull4(a: f64, b: f64, c: f64, d: f64) -> Interval {
        if a.is_nan() || b.is_nan() || c.is_nan() || d.is_nan() {
            return Interval::ENTIRE;
        }
        Interval {
            lo: a.min(b).min(c.min(d)),
            hi: a.max(b).max(c.max(d)),
        }
    }
    fn add(a: Interval, b: Interval) -> Interval {
        Interval::new(a.lo + b.lo, a.hi + b.hi)
    }
    fn sub(a: Interval, b: Interval) -> Interval {
        Interval::new(a.lo - b.hi, a.hi - b.lo)
    }
    fn mul(a: Interval, b: Interval) -> Interval {
        Interval::hull4(a.lo * b.lo, a.lo * b.hi, a.hi * b.lo, a.hi * b.hi)
    }
    fn div(a: Interval, b: Interval) -> Interval {
        if b.contains(0.0) {
            return Interval::ENTIRE;
        }
        Interval::mul(a, Interval::new(1.0 / b.hi, 1.0 / b.lo))
    }
    fn neg(a: Interval) -> Interval {
        Interval::new(-a.hi, -a.lo)
    }
    fn abs(a: Interval) -> Interval {
        if a.lo >= 0.0 {
            a
        } else if a.hi <= 0.0 {
            Interval::neg(a)
        } else {
            Interval::new(0.0, a.mag())
        }
    }
    /// A non-decreasing function applied to both ends.
    fn up(a: Interval, f: fn(f64) -> f64) -> Interval {
        Interval::new(f(a.lo), f(a.hi))
    }
    fn sqrt(a: Interval) -> Interval {
        Interval::new(a.lo.max(0.0).sqrt(), a.hi.max(0.0).sqrt())
    }
    fn ln(a: Interval) -> Interval {
        Interval::new(a.lo.max(0.0).ln(), a.hi.max(0.0).ln())
    }
    /// `sin` over the interval: the ends, and ±1 where a crest or trough
    /// lies inside.
    fn sin(a: Interval) -> Interval {
        if !a.is_bounded() || a.hi - a.lo >= TAU {
            return Interval::new(-1.0, 1.0);
        }
        let (s0, s1) = (a.lo.sin(), a.hi.sin());
        let mut out = Interval::new(s0.min(s1), s0.max(s1));
        let hits = |c: f64| {
            let k = ((a.lo - c) / TAU).ceil();
            c + k * TAU <= a.hi
        };
        if hits(PI / 2.0) {
            out.hi = 1.0;
        }
        if hits(-PI / 2.0) {
            out.lo = -1.0;
        }
        out
    }
    fn cos(a: Interval) -> Interval {
        Interval::sin(Interval::add(a, Interval::point(PI / 2.0)))
    }
    /// `a ^ b`: a point integer exponent by its parity, a positive base by
    /// exp(b ln a); otherwise the whole line.
    fn pow(a: Interval, b: Interval) -> Interval {
        if b.lo == b.hi && b.lo.fract() == 0.0 && b.lo.abs() <= 1024.0 {
            let k = b.lo as i32;
            if k == 0 {
                return Interval::point(1.0);
            }
            let p = if k % 2 == 0 {
                let m = Interval::abs(a);
                Interval::new(m.lo.powi(k.abs()), m.hi.powi(k.abs()))
            } else {
                Interval::new(a.lo.powi(k.abs()), a.hi.powi(k.abs()))
            };
            return if k > 0 {
                p
            } else {
                Interval::div(Interval::point(1.0), p)
            };
        }
        if a.lo > 0.0 {
            let l = Interval::ln(a);
            return Interval::up(Interval::mul(b, l), f64::exp);
        }
        Interval::ENTIRE
    }
}

impl FromStr for Interval {
    type Err = std::num::ParseFloatError;
    fn from_str(s: &str) -> std::result::Result<Interval, Self::Err> {
        s.parse::<f64>().map(Interval::point)
    }
}

/// The operators of [`Interval`] formulas: `+ - * / ^`, `min`, `max`, `abs`,
/// `sqrt`, `exp`, `ln`, `sin`, `cos`, `tanh` and the constants `PI`, `π`,
/// `E`, `TAU`, `τ`, with exmex's priorities for floats.
#[derive(Debug, Clone)]
pub struct IntervalOps;

impl MakeOperators<Interval> for IntervalOps {
    fn make<'a>() -> Vec<Operator<'a, Interval>> {
        let bin =
            |apply: fn(Interval, Interval) -> Interval, prio: i64, is_commutative: bool| BinOp {
                apply,
                prio,
                is_commutative,
            };
        vec![
            Operator::make_bin("^", bin(Interval::pow, 4, false)),
            Operator::make_bin("*", bin(Interval::mul, 2, true)),
            Operator::make_bin("/", bin(Interval::div, 3, false)),
            Operator::make_bin_unary("+", bin(Interval::add, 0, true), |a| a),
            Operator::make_bin_unary("-", bin(Interval::sub, 1, false), Interval::neg),
            Operator::make_bin(
                "min",
                bin(
                    |a, b| Interval::new(a.lo.min(b.lo), a.hi.min(b.hi)),
                    0,
                    true,
                ),
            ),
            Operator::make_bin(
                "max",
                bin(
                    |a, b| Interval::new(a.lo.max(b.lo), a.hi.max(b.hi)),
                    0,
                    true,
                ),
            ),
            Operator::make_unary("abs", Interval::abs),
            Operator::make_unary("sqrt", Interval::sqrt),
            Operator::make_unary("exp", |a| Interval::up(a, f64::exp)),
            Operator::make_unary("ln", Interval::ln),
            Operator::make_unary("sin", Interval::sin),
            Operator::make_unary("cos", Interval::cos),
            Operator::make_unary("tanh", |a| Interval::up(a, f64::tanh)),
            Operator::make_constant("PI", Interval::point(PI)),
            Operator::make_constant("π", Interval::point(PI)),
            Operator::make_constant("E", Interval::point(E)),
            Operator::make_constant("TAU", Interval::point(TAU)),
            Operator::make_constant("τ", Interval::point(TAU)),
        ]
    }
}

/// A variable of a law's formula.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Var {
    T,
    Pi,
    N,
    G,
    Y(Task),
    Ystar(Task),
    Count(Task),
}

/// The task a variable names: the entry's row i, its column j, or a fixed
/// task.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Task {
    I,
    J,
    K(usize),
}

/// The state a law is evaluated at: counts (the SSA) or fractions (the
/// closed-loop ODEs), with the fleet size N.
#[derive(Debug, Clone, Copy)]
pub enum State<'a> {
    /// Counts n_k; Y_k = n_k / N.
    Counts(&'a [i64]),
    /// Fractions Y_k; n_k = N Y_k.
    Fractions(&'a [f64]),
}

impl State<'_> {
    fn y(&self, k: usize, nf: f64) -> f64 {
        match self {
            State::Counts(n) => n[k] as f64 / nf,
            State::Fractions(y) => y[k],
        }
    }
    fn n(&self, k: usize, nf: f64) -> f64 {
        match self {
            State::Counts(n) => n[k] as f64,
            State::Fractions(y) => nf * y[k],
        }
    }
}

/// At most this many variables in a formula.
const MAX_VARS: usize = 256;

mod number {
    use exmex::MatchLiteral;
    // A number as written in a formula: digits with an optional fraction,
    // or a leading-point fraction, and an optional exponent (`1e-3`,
    // `2.5E+2`); exmex's own pattern has no exponent, and `1e-3` failed to
    // parse with a message about nodes and operators.
    exmex::literal_matcher_from_pattern!(
        Number,
        r"^(([0-9]+(\.[0-9]*)?|\.[0-9]+)([eE][+-]?[0-9]+)?)"
    );
}
pub use number::Number;

/// A formula of floats (a law's or a reference's), its numbers read by
/// [`Number`].
pub type Formula = FlatEx<f64, exmex::FloatOpsFactory<f64>, Number>;

/// Parse a formula: [`refuse_unary_minus_before_power`] and
/// [`refuse_chained_power`], then exmex with [`Number`].
///
/// # Errors
/// Either refusal, or a formula that does not parse (naming `topic`).
pub fn parse_formula(text: &str, topic: &str) -> Result<Formula> {
    refuse_unary_minus_before_power(text, topic)?;
    refuse_chained_power(text, topic)?;
    Formula::parse(text).map_err(|e| Error::invalid(topic, format!("`{text}` does not parse: {e}")))
}

/// Refuse `a^b^c` without brackets: exmex reads it left to right, as
/// `(a^b)^c` (`2^3^2` = 64), where mathematics reads `a^(b^c)` (512).
///
/// # Errors
/// Two `^` at one bracket depth with no other binary operator between them
/// (naming `topic`).
pub fn refuse_chained_power(text: &str, topic: &str) -> Result<()> {
    // Per bracket depth, whether the last binary operator there was `^`.
    let mut last_pow = vec![false];
    for (k, c) in text.char_indices() {
        match c {
            '(' => last_pow.push(false),
            ')' if last_pow.len() > 1 => {
                last_pow.pop();
            }
            ',' => *last_pow.last_mut().expect("a depth") = false,
            '^' => {
                let top = last_pow.last_mut().expect("a depth");
                if *top {
                    return Err(Error::invalid(
                        topic,
                        format!(
                            "`{text}`: the `^` at character {} follows another at the same depth, and the formula parser reads a^b^c as (a^b)^c: write the brackets, a^(b^c) or (a^b)^c",
                            text[..k].chars().count() + 1
                        ),
                    ));
                }
                *top = true;
            }
            '*' | '/' | '<' | '>' | '=' | '|' | '&' => {
                *last_pow.last_mut().expect("a depth") = false
            }
            '+' | '-' => {
                // An exponent's sign (`1e-3`, `3e+0`) is part of its number,
                // and a sign after an operator or a bracket (`2^+3`) is
                // unary: neither ends the power.
                let prev = text[..k].chars().next_back();
                let in_number = matches!(prev, Some('e' | 'E'))
                    && text[..k - 1]
                        .chars()
                        .next_back()
                        .is_some_and(|d| d.is_ascii_digit() || d == '.');
                let binary = text[..k]
                    .trim_end()
                    .chars()
                    .next_back()
                    .is_some_and(|p| p.is_alphanumeric() || p == '_' || p == '.' || p == ')');
                if binary && !in_number {
                    *last_pow.last_mut().expect("a depth") = false;
                }
            }
            _ => {}
        }
    }
    Ok(())
}

/// Where a formula's unary minus applies before a `^`: exmex gives its
/// unary operators a higher priority than every binary one, so it reads
/// `-x^2` as `(-x)^2` and `exp(-(t - a)^2)` as `exp((t - a)^2)`, silently
/// not the written mathematics. The byte offset of the first such minus
/// (the operand after it, a number, a name, a call or a bracket, is
/// followed by `^`), or `None`. A minus after `(`, `,`, an operator or at
/// the start is unary; a number's exponent (`1e-3`) is part of the number.
pub fn unary_minus_before_power(text: &str) -> Option<usize> {
    let b = text.as_bytes();
    let n = b.len();
    let skip_ws = |mut i: usize| {
        while i < n && b[i].is_ascii_whitespace() {
            i += 1;
        }
        i
    };
    let number = |mut i: usize| {
        while i < n && (b[i].is_ascii_digit() || b[i] == b'.') {
            i += 1;
        }
        if i < n && (b[i] == b'e' || b[i] == b'E') {
            let mut j = i + 1;
            if j < n && (b[j] == b'+' || b[j] == b'-') {
                j += 1;
            }
            if j < n && b[j].is_ascii_digit() {
                i = j;
                while i < n && b[i].is_ascii_digit() {
                    i += 1;
                }
            }
        }
        i
    };
    let name = |mut i: usize| {
        while i < n && (b[i].is_ascii_alphanumeric() || b[i] == b'_') {
            i += 1;
        }
        i
    };
    // The end of the bracket opening at `i` (past its `)`), or the text's end.
    let group = |mut i: usize| {
        let mut depth = 0usize;
        while i < n {
            match b[i] {
                b'(' => depth += 1,
                b')' => {
                    depth -= 1;
                    if depth == 0 {
                        return i + 1;
                    }
                }
                _ => {}
            }
            i += 1;
        }
        n
    };
    // The end of the operand starting at `i` (after unary signs), if any.
    let operand = |i: usize| -> Option<usize> {
        let mut i = skip_ws(i);
        while i < n && (b[i] == b'-' || b[i] == b'+') {
            i = skip_ws(i + 1);
        }
        match b.get(i)? {
            b'(' => Some(group(i)),
            c if c.is_ascii_digit() || *c == b'.' => Some(number(i)),
            c if c.is_ascii_alphabetic() || *c == b'_' => {
                let j = skip_ws(name(i));
                Some(if b.get(j) == Some(&b'(') { group(j) } else { j })
            }
            _ => None,
        }
    };
    let mut after_operand = false;
    let mut i = 0;
    while i < n {
        let c = b[i];
        if c.is_ascii_whitespace() {
            i += 1;
        } else if c.is_ascii_digit() || c == b'.' {
            i = number(i);
            after_operand = true;
        } else if c.is_ascii_alphabetic() || c == b'_' {
            i = name(i);
            after_operand = true;
        } else if c == b')' {
            i += 1;
            after_operand = true;
        } else {
            if c == b'-' && !after_operand {
                if let Some(end) = operand(i + 1) {
                    if b.get(skip_ws(end)) == Some(&b'^') {
                        return Some(i);
                    }
                }
            }
            i += 1;
            after_operand = false;
        }
    }
    None
}

/// [`unary_minus_before_power`] as the error of the key `topic`.
///
/// # Errors
/// A unary minus that exmex would apply before a `^`.
pub fn refuse_unary_minus_before_power(text: &str, topic: &str) -> Result<()> {
    match unary_minus_before_power(text) {
        None => Ok(()),
        Some(at) => Err(Error::invalid(
            topic,
            format!(
                "`{text}`: the minus at character {} comes before a `^`, and the formula parser applies it first (`-x^2` would be (-x)^2 = x^2): write -(x^2) for the negative of a power, or (-x)^2 for the power of a negative",
                text[..at].chars().count() + 1
            ),
        )),
    }
}

/// `K^c_ij` given as a formula (`control.formula`).
#[derive(Debug, Clone)]
pub struct ExprLaw {
    text: String,
    f: Formula,
    iv: Option<FlatEx<Interval, IntervalOps, Number>>,
    vars: Vec<Var>,
}

impl ExprLaw {
    /// Parse `text` for a model with `m` tasks; `topic` names the key in
    /// errors.
    ///
    /// # Errors
    /// A formula that does not parse, or a variable that is none of `t`,
    /// `pi`, `N`, `G`, `Y_i`, `Y_j`, `Ystar_i`, `Ystar_j`, `n_i`, `n_j`,
    /// `Y_<k>`, `Ystar_<k>`, `n_<k>` (k < M).
    pub fn parse(text: &str, m: usize, topic: &str) -> Result<ExprLaw> {
        let f = parse_formula(text, topic)?;
        let names = f.var_names().to_vec();
        if names.len() > MAX_VARS {
            return Err(Error::invalid(
                topic,
                format!("`{text}` has {} variables; at most {MAX_VARS}", names.len()),
            ));
        }
        let mut vars = Vec::with_capacity(names.len());
        for name in &names {
            vars.push(var_of(name, m).ok_or_else(|| {
                Error::invalid(
                    topic,
                    format!("`{text}`: unknown variable `{name}` (a law may use t, pi, N, G, Y_i, Y_j, Ystar_i, Ystar_j, n_i, n_j, and Y_k, Ystar_k, n_k for a task k below {m})"),
                )
            })?);
        }
        // The interval form, where every operator has one; the same text
        // gives the same variables in the same order.
        let iv = FlatEx::<Interval, IntervalOps, Number>::parse(text)
            .ok()
            .filter(|e| e.var_names() == names.as_slice());
        Ok(ExprLaw {
            text: text.to_string(),
            f,
            iv,
            vars,
        })
    }

    /// The formula.
    pub fn text(&self) -> &str {
        &self.text
    }

    /// Whether Extrande can bound the formula by interval arithmetic.
    pub fn has_interval_form(&self) -> bool {
        self.iv.is_some()
    }

    /// `K^c_ij` at reference time `t`, with gain `g` (ODE units), state `x`,
    /// fleet size `nf` and reference `ystar`.
    pub fn k(
        &self,
        t: f64,
        ij: (usize, usize),
        g: f64,
        x: State<'_>,
        nf: f64,
        ystar: &[f64],
    ) -> f64 {
        let mut args = [0.0f64; MAX_VARS];
        for (a, v) in args.iter_mut().zip(&self.vars) {
            *a = match *v {
                Var::T => t,
                Var::Pi => PI,
                Var::N => nf,
                Var::G => g,
                Var::Y(task) => x.y(index(task, ij), nf),
                Var::Ystar(task) => ystar[index(task, ij)],
                Var::Count(task) => x.n(index(task, ij), nf),
            };
        }
        self.f.eval(&args[..self.vars.len()]).unwrap_or(f64::NAN)
    }

    /// The range of `K^c_ij` for t in `[ta, tb]` and each Y*_k in
    /// `[lo_k, hi_k]`, the state fixed, widened by 1e-12 relative (MODEL.md
    /// §12.2); `None` without an interval form.
    #[allow(clippy::too_many_arguments)]
    pub fn k_range(
        &self,
        (ta, tb): (f64, f64),
        ij: (usize, usize),
        g: f64,
        x: State<'_>,
        nf: f64,
        lo: &[f64],
        hi: &[f64],
    ) -> Option<Interval> {
        let iv = self.iv.as_ref()?;
        let mut args = [Interval::default(); MAX_VARS];
        for (a, v) in args.iter_mut().zip(&self.vars) {
            *a = match *v {
                Var::T => Interval::new(ta, tb),
                Var::Pi => Interval::point(PI),
                Var::N => Interval::point(nf),
                Var::G => Interval::point(g),
                Var::Y(task) => Interval::point(x.y(index(task, ij), nf)),
                Var::Ystar(task) => {
                    let k = index(task, ij);
                    Interval::new(lo[k], hi[k])
                }
                Var::Count(task) => Interval::point(x.n(index(task, ij), nf)),
            };
        }
        let r = iv.eval(&args[..self.vars.len()]).ok()?;
        let widen = |v: f64| 1e-12 * v.abs();
        Some(Interval::new(r.lo - widen(r.lo), r.hi + widen(r.hi)))
    }
}

fn index(t: Task, (i, j): (usize, usize)) -> usize {
    match t {
        Task::I => i,
        Task::J => j,
        Task::K(k) => k,
    }
}

/// The variable a name stands for.
fn var_of(name: &str, m: usize) -> Option<Var> {
    let task = |s: &str| -> Option<Task> {
        match s {
            "i" => Some(Task::I),
            "j" => Some(Task::J),
            _ => s
                .parse::<usize>()
                .ok()
                .filter(|&k| k < m && (k == 0 || !s.starts_with('0')))
                .map(Task::K),
        }
    };
    match name {
        "t" => Some(Var::T),
        "pi" => Some(Var::Pi),
        "N" => Some(Var::N),
        "G" => Some(Var::G),
        _ => {
            if let Some(s) = name.strip_prefix("Ystar_") {
                task(s).map(Var::Ystar)
            } else if let Some(s) = name.strip_prefix("Y_") {
                task(s).map(Var::Y)
            } else if let Some(s) = name.strip_prefix("n_") {
                task(s).map(Var::Count)
            } else {
                None
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::rng::test_unit as lcg;

    /// Numbers with an exponent parse (they failed with a message about
    /// nodes and operators), in the float and the interval forms; `a^b^c`
    /// without brackets is refused (exmex reads it as (a^b)^c).
    #[test]
    fn numbers_with_exponents_parse_and_chained_powers_are_refused() {
        let val = |f: &str| parse_formula(f, "f").unwrap().eval(&[]).unwrap();
        for (f, v) in [
            ("1e-1", 0.1),
            ("2.5e-1*2+1", 1.5),
            (".5E+1", 5.0),
            ("3E2", 300.0),
            ("1.e1", 10.0),
            ("2^(3^2)", 512.0),
            ("(2^3)^2", 64.0),
            ("2^2+3^2", 13.0),
            ("max(2^2, 3^2)", 9.0),
            ("1e-3^2", 1e-6),
            ("2^1e-1", 2f64.powf(0.1)),
        ] {
            assert!(
                (val(f) - v).abs() <= 1e-12 * v.abs(),
                "{f}: {} against {v}",
                val(f)
            );
        }
        let law = ExprLaw::parse("1e-3*G*abs(Ystar_i - Y_i)", 3, "control.formula").unwrap();
        assert!(law.has_interval_form());
        for f in [
            "2^3^2", "x^2^y", "(t^2^2)", "2^1e-1^2", "2^3e+0^2", "2^+3^2", "2^ +3^2",
        ] {
            let e = parse_formula(f, "f").unwrap_err().to_string();
            assert!(e.contains("a^(b^c)"), "{f}: {e}");
        }
    }

    /// exmex applies a unary minus before `^` (`-2^2` is 4), so a formula
    /// whose minus would be read so is refused, naming the key and the
    /// character; the minus of a difference, of a bracketed power, of a
    /// number's exponent or of an exponent itself is left alone.
    #[test]
    fn a_minus_before_a_power_is_refused() {
        let eval = |f: &str| exmex::eval_str::<f64>(f).unwrap();
        assert_eq!(eval("-2^2"), 4.0, "exmex's reading, which the check guards");
        assert_eq!(eval("-(2^2)"), -4.0);
        for (f, at) in [
            ("-x^2", 0),
            ("exp(-(t - 0.5)^2 / 0.1)", 4),
            ("- 3 ^ 2", 0),
            ("-sin(t)^2", 0),
            ("x*-y^2", 2),
            ("2^-x^2", 2),
            ("1 + (-t)^2 - (-t^2)", 14),
            ("G * exp(-(Ystar_i - Y_i)^2 / 0.1)", 8),
            ("--x^2", 0),
            ("-1.5e-3^2", 0),
        ] {
            assert_eq!(unary_minus_before_power(f), Some(at), "{f}");
        }
        for f in [
            "-(x^2)",
            "(-x)^2",
            "a - x^2",
            "-x*y^2",
            "2^-x",
            "1e-3^2",
            "t^2 - 1",
            "exp(-t) * 2^3",
            "min(-0.3, 2)^2",
            "-sin(t^2)",
            "0.45 + 0.3*sin(2*pi*t/12.42)",
        ] {
            assert_eq!(unary_minus_before_power(f), None, "{f}");
        }
        let e = ExprLaw::parse("G * exp(-(Ystar_i - Y_i)^2)", 3, "control.formula")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("control.formula") && e.contains("character 9"),
            "{e}"
        );
        assert!(ExprLaw::parse("G * exp(-((Ystar_i - Y_i)^2))", 3, "control.formula").is_ok());
    }

    #[test]
    fn the_papers_law_as_a_formula_is_the_papers_law() {
        let law = ExprLaw::parse("G * (Ystar_i / Y_i - 1)", 3, "control.formula").unwrap();
        assert!(law.has_interval_form());
        let n = [20i64, 50, 32];
        let ystar = [0.3, 0.4, 0.3];
        for (i, j) in [(1, 0), (2, 1), (0, 2)] {
            let g = 3.06;
            let want = g * (ystar[i] / (n[i] as f64 / 102.0) - 1.0);
            let got = law.k(4.0, (i, j), g, State::Counts(&n), 102.0, &ystar);
            assert!(
                (got - want).abs() <= 1e-15 * want.abs(),
                "{got} against {want}"
            );
            // Fractions give the same value.
            let y: Vec<f64> = n.iter().map(|&c| c as f64 / 102.0).collect();
            let gf = law.k(4.0, (i, j), g, State::Fractions(&y), 102.0, &ystar);
            assert_eq!(got, gf);
        }
    }

    #[test]
    fn interval_ranges_hold_every_value_in_the_box() {
        // Formulas over every operator of the interval form: 2000 random
        // boxes each, 50 points per box, every value inside the range.
        let formulas = [
            "G * (Ystar_i / Y_i - 1)",
            "min(G * (Ystar_i - Y_i) / Y_i, 2) + max(Ystar_j, 0.1)",
            "G * sin(2*pi*t/12.42) * abs(Ystar_0 - Y_0) + cos(t) ^ 2",
            "G * tanh(4 * (Ystar_i - Y_i)) * exp(-t/50) + sqrt(Ystar_1) - ln(1 + Ystar_2)",
            "(Ystar_i - Y_i) ^ 3 * n_j / N + (Ystar_i + 0.5) ^ -2 + Ystar_j ^ 0.5",
            "-Ystar_0 * t + PI * E - TAU / τ",
        ];
        let mut st = 5u64;
        for f in formulas {
            let law = ExprLaw::parse(f, 3, "control.formula").unwrap();
            assert!(law.has_interval_form(), "{f}");
            for _ in 0..2000 {
                let n = [
                    1 + (lcg(&mut st) * 50.0) as i64,
                    1 + (lcg(&mut st) * 50.0) as i64,
                    1 + (lcg(&mut st) * 50.0) as i64,
                ];
                let nf = n.iter().sum::<i64>() as f64;
                let (mut lo, mut hi) = ([0.0; 3], [0.0; 3]);
                for k in 0..3 {
                    let (a, b) = (lcg(&mut st), lcg(&mut st) * 0.2);
                    lo[k] = a * 0.8;
                    hi[k] = lo[k] + b;
                }
                let ta = lcg(&mut st) * 100.0;
                let tb = ta + lcg(&mut st) * lcg(&mut st) * 20.0;
                let (i, j) = (1, 2);
                let g = 3.0 * lcg(&mut st);
                let r = law
                    .k_range((ta, tb), (i, j), g, State::Counts(&n), nf, &lo, &hi)
                    .unwrap();
                for _ in 0..50 {
                    let t = ta + lcg(&mut st) * (tb - ta);
                    let ys: Vec<f64> = (0..3)
                        .map(|k| lo[k] + lcg(&mut st) * (hi[k] - lo[k]))
                        .collect();
                    let v = law.k(t, (i, j), g, State::Counts(&n), nf, &ys);
                    assert!(
                        r.lo <= v && v <= r.hi,
                        "{f}: {v} outside [{}, {}] at t {t} in [{ta}, {tb}], Y* {ys:?} in {lo:?}..{hi:?}, n {n:?}",
                        r.lo,
                        r.hi
                    );
                }
            }
        }
    }

    #[test]
    fn ranges_that_cannot_be_bounded_say_so() {
        // A divisor whose range holds 0: the whole line.
        let law = ExprLaw::parse("1 / (Ystar_0 - 0.3)", 3, "control.formula").unwrap();
        let r = law
            .k_range(
                (0.0, 1.0),
                (1, 0),
                1.0,
                State::Counts(&[1, 1, 1]),
                3.0,
                &[0.2; 3],
                &[0.4; 3],
            )
            .unwrap();
        assert!(!r.is_bounded());
        // An operator without an interval form (tan): no range at all.
        let law = ExprLaw::parse("tan(Ystar_0)", 3, "control.formula").unwrap();
        assert!(!law.has_interval_form());
        assert!(law
            .k_range(
                (0.0, 1.0),
                (1, 0),
                1.0,
                State::Counts(&[1, 1, 1]),
                3.0,
                &[0.2; 3],
                &[0.4; 3]
            )
            .is_none());
        // Unknown variables and tasks are named.
        for (f, bad) in [
            ("G * x", "`x`"),
            ("Ystar_3", "`Ystar_3`"),
            ("n_01", "`n_01`"),
        ] {
            let e = ExprLaw::parse(f, 3, "control.formula")
                .unwrap_err()
                .to_string();
            assert!(e.contains(bad) && e.contains("control.formula"), "{e}");
        }
    }
}
