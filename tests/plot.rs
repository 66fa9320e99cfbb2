//! Plots: each kind is built from the tables of a small sweep and checked as
//! data (series, points, values against the tables), then rendered to PNG and
//! SVG and checked as files.

use crate::common;

use common::SMALL;
use ensemble::error::Error;
use ensemble::output::{f64_col, read_parquet, u64_col, write_parquet};
use ensemble::plot::{self, BandMethod, Kind, Mark, PlotArgs};
use ensemble::runner::{self, RunOptions};
use ensemble::sweep::{Request, Sweep};
use polars::prelude::*;
use std::path::{Path, PathBuf};

/// Run a spec through the library into `out`.
fn sweep(spec: &str, out: &Path, timeseries: bool) -> PathBuf {
    let sw = Sweep::resolve(Request {
        origin: "test.toml".into(),
        spec_text: spec.into(),
        sets: vec![],
        replicates: None,
        seed: None,
        timeseries,
    })
    .unwrap();
    runner::run(
        &sw,
        &RunOptions {
            out: out.to_path_buf(),
            threads: 2,
            resume: false,
            shard: (0, 1),
            quiet: true,
            force: false,
        },
    )
    .unwrap();
    out.to_path_buf()
}

/// One cell, 3 replicates, 401 output times.
const DENSE: &str = r#"
name = "dense"
replicates = 3
seed = 8
t_end = 20.0
dt_out = 0.05
[model]
preset = "example1"
[init]
counts = [4, 20, 20]
"#;

/// Open loop without a floor: extinction over N x network.
const EXTINCT: &str = r#"
name = "extinct"
replicates = 20
seed = 3
t_end = 20.0
dt_out = 1.0
[model]
preset = "example1"
[init]
N = 10
[ssa]
floor = "off"
[grid]
"init.N" = [5, 10, 40]
"ssa.network" = ["pairwise", "triadic"]
"#;

/// A zip axis (two keys that move together) crossed with the method.
const ZIPPED: &str = r#"
name = "zipped"
replicates = 3
seed = 2
t_end = 5.0
dt_out = 0.5
[model]
preset = "example1"
[init]
N = 40
fractions = [0.1, 0.45, 0.45]
[control]
gain_units = "ode"
gains = { "10" = 2.0, "12" = 0.2, "20" = 1.5, "21" = 0.4 }
[grid]
"control.method" = ["extrande", "frozen"]
[[zip]]
"control.gains.10" = [1.0, 2.0, 4.0]
"control.gains.20" = [0.75, 1.5, 3.0]
"#;

const NETWORK: &str = r#"
name = "birth"
replicates = 2
t_end = 2.0
dt_out = 1.0
[network]
species = ["X"]
initial = { X = 10 }
[[network.reaction]]
name = "birth"
reactants = { X = 1 }
products = { X = 2 }
rate = 0.1
"#;

struct Fixture {
    _tmp: tempfile::TempDir,
    small: PathBuf,
    small_no_ts: PathBuf,
    dense: PathBuf,
    extinct: PathBuf,
    zipped: PathBuf,
}

fn fixture() -> &'static Fixture {
    static F: std::sync::OnceLock<Fixture> = std::sync::OnceLock::new();
    F.get_or_init(|| {
        let tmp = tempfile::tempdir().unwrap();
        let small = sweep(SMALL, &tmp.path().join("small"), true);
        let small_no_ts = sweep(SMALL, &tmp.path().join("small_no_ts"), false);
        let dense = sweep(DENSE, &tmp.path().join("dense"), true);
        let extinct = sweep(EXTINCT, &tmp.path().join("extinct"), false);
        let zipped = sweep(ZIPPED, &tmp.path().join("zipped"), false);
        Fixture {
            _tmp: tmp,
            small,
            small_no_ts,
            dense,
            extinct,
            zipped,
        }
    })
}

fn out_dir() -> tempfile::TempDir {
    tempfile::tempdir().unwrap()
}

/// Rows of the timeseries of one cell, task and time: the fractions.
fn fractions_at(dir: &Path, cell: u64, task: u64, t: f64) -> Vec<f64> {
    let df = read_parquet(&dir.join("timeseries.parquet")).unwrap();
    let c = u64_col(&df, "cell_id").unwrap();
    let k = u64_col(&df, "task").unwrap();
    let tt = f64_col(&df, "t").unwrap();
    let f = f64_col(&df, "fraction").unwrap();
    (0..df.height())
        .filter(|&r| c[r] == cell && k[r] == task && (tt[r] - t).abs() < 1e-9)
        .map(|r| f[r])
        .collect()
}

#[test]
fn trajectories_have_one_line_per_task_and_dots_per_trial_and_task() {
    let f = fixture();
    let fig = plot::trajectories(&f.small, 1, 3).unwrap();
    let lines: Vec<_> = fig.series_with(Mark::Line).collect();
    let dots: Vec<_> = fig.series_with(Mark::Dots).collect();
    assert_eq!(lines.len(), 3);
    assert_eq!(dots.len(), 3 * 3);
    assert_eq!(fig.series.len(), 12);
    for s in fig.series.iter() {
        assert_eq!(s.points.len(), 41, "{}", s.name);
    }
    // Dots are the table's fractions of the first replicates.
    let s = fig.series_named("task 2: trial 1").unwrap();
    assert_eq!(s.colour, 2);
    let want = fractions_at(&f.small, 1, 2, 10.0);
    assert_eq!(want.len(), 7);
    assert!((s.points[20].y - want[1]).abs() < 1e-12);
    assert_eq!(s.points[20].x, 10.0);
    // One legend entry per reference line and one per task for the dots.
    assert_eq!(fig.series.iter().filter(|s| s.legend.is_some()).count(), 6);
    assert!(fig.title.contains("small"), "{}", fig.title);
    assert!(fig.title.contains("cell 1"), "{}", fig.title);
    assert!(
        fig.title.contains("control.method=extrande"),
        "{}",
        fig.title
    );
    assert!(
        fig.x.label.contains("(model time units)"),
        "{}",
        fig.x.label
    );
    assert!(fig.y.label.contains("fraction"));
    // Asking for more trials than there are shows them all.
    let all = plot::trajectories(&f.small, 0, 50).unwrap();
    assert_eq!(all.series_with(Mark::Dots).count(), 7 * 3);
}

#[test]
fn long_trajectories_are_thinned_to_at_most_max_dots() {
    let f = fixture();
    let fig = plot::trajectories(&f.dense, 0, 5).unwrap();
    assert_eq!(fig.series_with(Mark::Dots).count(), 3 * 3);
    let stride = plot::build::dot_stride(401);
    assert_eq!(stride, 3);
    for s in fig.series_with(Mark::Dots) {
        assert_eq!(s.points.len(), 401usize.div_ceil(stride));
        assert!(s.points.len() <= plot::build::MAX_DOTS);
    }
    for s in fig.series_with(Mark::Line) {
        assert_eq!(s.points.len(), 401);
    }
}

#[test]
fn band_has_band_mean_and_reference_per_task() {
    let f = fixture();
    let fig = plot::band(&f.small, 2, BandMethod::Se).unwrap();
    assert_eq!(fig.series_with(Mark::Band).count(), 3);
    assert_eq!(fig.series_with(Mark::Line).count(), 6);
    assert_eq!(fig.series.iter().filter(|s| s.dashed).count(), 3);
    for s in &fig.series {
        assert_eq!(s.points.len(), 41, "{}", s.name);
    }
    let b = fig.series_with(Mark::Band).next().unwrap();
    assert!(b.legend.as_ref().unwrap().contains("t95 SE"));
    // Mean and band at t = 10 from the table.
    let v = fractions_at(&f.small, 2, 0, 10.0);
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let sd = (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    let p = b.points[20];
    assert!((p.y - mean).abs() < 1e-12);
    // Student t, as the summary's intervals: the same rule everywhere.
    let t = ensemble::stats::t_quantile(0.975, n - 1.0);
    assert!(t > 1.96, "{t}");
    assert!((p.hi.unwrap() - (mean + t * sd / n.sqrt())).abs() < 1e-12);
    assert!((p.lo.unwrap() - (mean - t * sd / n.sqrt())).abs() < 1e-12);

    let q = plot::band(&f.small, 2, BandMethod::Quantile).unwrap();
    let b = q.series_with(Mark::Band).next().unwrap();
    assert!(b.legend.as_ref().unwrap().contains("quantiles"));
    let p = b.points[20];
    let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    assert!(p.lo.unwrap() >= lo - 1e-12 && p.hi.unwrap() <= hi + 1e-12);
    assert!(p.lo.unwrap() <= p.hi.unwrap());
}

#[test]
fn heatmap_has_one_cell_per_pair_with_the_mean_rmse() {
    let f = fixture();
    let fig = plot::heatmap(&f.small, None, None, "rmse", &[]).unwrap();
    assert_eq!(fig.series.len(), 1);
    let cells = &fig.series[0];
    assert_eq!(cells.mark, Mark::Cells);
    assert_eq!(cells.points.len(), 4);
    assert_eq!(
        fig.x.categories.as_deref().unwrap(),
        ["extrande".to_string(), "frozen".to_string()]
    );
    assert_eq!(fig.y.categories.as_ref().unwrap().len(), 2);
    assert!(fig.colour_bar.is_some());
    // Each pair is one cell here: its value is the summary's rmse_mean.
    let s = read_parquet(&f.small.join("summary.parquet")).unwrap();
    let rm = f64_col(&s, "rmse_mean").unwrap();
    // Cells in grid order: cell id = x * 2 + y (first axis slowest).
    for p in &cells.points {
        let id = (p.x as usize) * 2 + p.y as usize;
        assert!(
            (p.value.unwrap() - rm[id]).abs() < 1e-12,
            "{p:?} vs {}",
            rm[id]
        );
    }
    // A per-cell metric from summary.parquet.
    let fig = plot::heatmap(
        &f.small,
        Some("init.counts"),
        Some("control.method"),
        "rmse_of_mean",
        &[],
    )
    .unwrap();
    assert_eq!(fig.series[0].points.len(), 4);
    assert_eq!(fig.x.label, "init.counts");
    // A filter leaves one row.
    let fig = plot::heatmap(
        &f.small,
        None,
        None,
        "rmse",
        &["control.method=frozen".into()],
    )
    .unwrap();
    assert_eq!(fig.series[0].points.len(), 2);
    assert!(fig.title.contains("where control.method=frozen"));
}

#[test]
fn heatmap_defaults_skip_keys_of_the_same_zip_axis() {
    let f = fixture();
    let fig = plot::heatmap(&f.zipped, Some("control.gains.10"), None, "rmse", &[]).unwrap();
    assert_eq!(fig.y.label, "control.method");
    assert_eq!(fig.series[0].points.len(), 3 * 2);
    assert_eq!(
        fig.x.categories.as_deref().unwrap(),
        ["1.0".to_string(), "2.0".to_string(), "4.0".to_string()]
    );
    let e = plot::heatmap(
        &f.zipped,
        Some("control.gains.10"),
        Some("control.gains.20"),
        "rmse",
        &[],
    )
    .unwrap_err();
    assert!(e.to_string().contains("move together"), "{e}");
}

#[test]
fn extinction_has_one_series_per_other_axis_value_with_wilson_intervals() {
    let f = fixture();
    let fig = plot::extinction(&f.extinct, None, &[]).unwrap();
    assert_eq!(fig.series.len(), 2);
    assert!(fig.x.categories.is_none(), "init.N is numeric");
    assert!(fig.x.label.contains("init.N"));
    let df = read_parquet(&f.extinct.join("trials.parquet")).unwrap();
    let n_col = f64_col(&df, "init.N").unwrap();
    let net = df
        .column("ssa.network")
        .unwrap()
        .cast(&DataType::String)
        .unwrap();
    let net = net.str().unwrap();
    let ext = f64_col(&df, "extinct").unwrap();
    for s in &fig.series {
        assert_eq!(s.mark, Mark::Interval);
        assert_eq!(s.points.len(), 3, "{}", s.name);
        let which = s.name.strip_prefix("ssa.network=").unwrap();
        for p in &s.points {
            let rows: Vec<usize> = (0..df.height())
                .filter(|&r| n_col[r] == p.x && net.get(r) == Some(which))
                .collect();
            assert_eq!(rows.len(), 20);
            let k = rows.iter().filter(|&&r| ext[r] > 0.5).count() as u64;
            assert!((p.y - k as f64 / 20.0).abs() < 1e-12);
            let (lo, hi) = ensemble::stats::wilson95(k, 20);
            assert_eq!((p.lo.unwrap(), p.hi.unwrap()), (lo, hi));
        }
    }
    // Against the other axis: categorical x, one series per N.
    let fig = plot::extinction(&f.extinct, Some("ssa.network"), &[]).unwrap();
    assert_eq!(fig.series.len(), 3);
    assert_eq!(fig.x.categories.as_ref().unwrap().len(), 2);
    let fig = plot::extinction(&f.extinct, None, &["ssa.network=triadic".into()]).unwrap();
    assert_eq!(fig.series.len(), 1);
    assert_eq!(fig.series[0].name, "all trials");
    // With the floor on nothing can go extinct: the figure says why.
    let fig = plot::extinction(&f.small, None, &[]).unwrap();
    assert!(
        fig.notes.iter().any(|n| n.contains("floor = \"reject\"")),
        "{:?}",
        fig.notes
    );
}

#[test]
fn tank_plot_works_from_the_timeseries_schema_alone() {
    let f = fixture();
    let tmp = out_dir();
    // A bare folder holding only a timeseries table, as a replay writes it.
    let tank = tmp.path().join("tank");
    std::fs::create_dir_all(&tank).unwrap();
    std::fs::copy(
        f.dense.join("timeseries.parquet"),
        tank.join("timeseries.parquet"),
    )
    .unwrap();
    let fig = plot::tank(&tank, &f.small, 0, BandMethod::Se).unwrap();
    assert_eq!(fig.series_with(Mark::Band).count(), 3);
    assert_eq!(fig.series_with(Mark::Line).count(), 6);
    assert_eq!(fig.series_with(Mark::Step).count(), 3 * 3);
    for s in fig.series_with(Mark::Step) {
        assert_eq!(s.points.len(), 401);
    }
    assert!(fig.title.contains("tank"));
    assert!(!fig.title.contains("tank tank"), "{}", fig.title);
    assert_eq!(fig.x.label, plot::build::TANK_TIME_LABEL);
    assert_eq!(fig.x.range, (0.0, 20.0));

    // Without fraction and reference columns: fractions from the counts.
    let df = read_parquet(&tank.join("timeseries.parquet")).unwrap();
    let mut bare = df
        .select(["cell_id", "replicate", "t", "task", "count"])
        .unwrap();
    let counts_only = tmp.path().join("counts_only");
    std::fs::create_dir_all(&counts_only).unwrap();
    write_parquet(&counts_only.join("timeseries.parquet"), &mut bare, None).unwrap();
    let fig2 = plot::tank(&counts_only, &f.small, 0, BandMethod::Se).unwrap();
    let a = fig.series_named("task 1: tank 2").unwrap();
    let b = fig2.series_named("task 1: tank 2").unwrap();
    for (p, q) in a.points.iter().zip(&b.points) {
        assert!((p.y - q.y).abs() < 1e-12);
    }

    // A replay of several logs holds one cell each: every log is drawn
    // (only the first was, and the title said "1 log").
    let mut second = df.clone();
    let n = second.height();
    second
        .replace("cell_id", Column::new("cell_id".into(), vec![1u32; n]))
        .unwrap();
    let mut two = df.vstack(&second).unwrap();
    let two_logs = tmp.path().join("two_logs");
    std::fs::create_dir_all(&two_logs).unwrap();
    write_parquet(&two_logs.join("timeseries.parquet"), &mut two, None).unwrap();
    let fig3 = plot::tank(&two_logs, &f.small, 0, BandMethod::Se).unwrap();
    assert_eq!(fig3.series_with(Mark::Step).count(), 2 * 3 * 3);
    assert!(fig3
        .series_named("task 1: tank log 1 replicate 2")
        .is_some());
    assert!(fig3.title.contains("(6 logs)"), "{}", fig3.title);

    // The whole path through `run`, with a sweep folder as the tank folder.
    let mut args = PlotArgs::new(&f.dense, Kind::Tank);
    args.ensemble = Some(f.small.clone());
    args.out = Some(tmp.path().join("tank.png"));
    let out = plot::run(&args).unwrap();
    check_png(&out);
    args.ensemble = None;
    let e = plot::run(&args).unwrap_err();
    assert!(matches!(e, Error::Invalid { .. }));
    assert!(e.to_string().contains("--ensemble"), "{e}");
}

fn check_png(path: &Path) -> (u32, u32) {
    let bytes = std::fs::read(path).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{}", path.display());
    // IHDR is the first chunk: length 13.
    assert_eq!(&bytes[8..16], b"\x00\x00\x00\x0dIHDR");
    let img = image::load_from_memory_with_format(&bytes, image::ImageFormat::Png).unwrap();
    assert!(img.width() >= 800 && img.height() >= 500);
    // Not blank: some pixels are neither white nor one colour.
    let rgb = img.to_rgb8();
    let dark = rgb
        .pixels()
        .filter(|p| p.0.iter().all(|&c| c < 100))
        .count();
    assert!(dark > 500, "{} has almost no text or axes", path.display());
    (img.width(), img.height())
}

fn read_svg(path: &Path) -> String {
    let s = std::fs::read_to_string(path).unwrap();
    assert!(
        s.trim_start().starts_with("<svg"),
        "{}",
        &s[..s.len().min(100)]
    );
    assert!(s.trim_end().ends_with("</svg>"));
    assert_eq!(s.matches("<svg").count(), 1);
    s
}

#[test]
fn every_kind_renders_to_png_and_svg() {
    let f = fixture();
    let tmp = out_dir();
    let cases: Vec<(Kind, &PathBuf)> = vec![
        (Kind::Trajectories, &f.small),
        (Kind::Band, &f.small),
        (Kind::Heatmap, &f.small),
        (Kind::Extinction, &f.extinct),
        (Kind::Tank, &f.dense),
    ];
    for (kind, dir) in cases {
        for ext in ["png", "svg"] {
            let mut args = PlotArgs::new(dir, kind);
            args.out = Some(tmp.path().join(format!("sub/{}.{ext}", kind.as_str())));
            if kind == Kind::Tank {
                args.ensemble = Some(f.small.clone());
            }
            let out = plot::run(&args).unwrap();
            assert_eq!(out, args.out.clone().unwrap());
            if ext == "png" {
                check_png(&out);
            } else {
                read_svg(&out);
            }
            // PLOT_TEST_KEEP=DIR keeps the rendered files for a look.
            if let Some(keep) = std::env::var_os("PLOT_TEST_KEEP") {
                std::fs::create_dir_all(&keep).unwrap();
                std::fs::copy(&out, Path::new(&keep).join(out.file_name().unwrap())).unwrap();
            }
        }
    }
    // The default output file.
    let copy = tmp.path().join("copy");
    std::fs::create_dir_all(&copy).unwrap();
    for t in [
        "timeseries.parquet",
        "summary.parquet",
        "trials.parquet",
        "manifest.json",
    ] {
        std::fs::copy(f.small.join(t), copy.join(t)).unwrap();
    }
    let out = plot::run(&PlotArgs::new(&copy, Kind::Band)).unwrap();
    assert_eq!(out, copy.join("plot-band.png"));
    check_png(&out);
}

#[test]
fn svg_holds_one_element_per_band_and_dot() {
    let f = fixture();
    let tmp = out_dir();
    // Bands are the only polygons.
    let fig = plot::band(&f.small, 0, BandMethod::Se).unwrap();
    let p = tmp.path().join("band.svg");
    plot::render(&fig, &p).unwrap();
    let s = read_svg(&p);
    assert_eq!(
        s.matches("<polygon").count(),
        fig.series_with(Mark::Band).count()
    );
    // Every dot is a circle, plus one per legend entry of a dot series.
    let fig = plot::trajectories(&f.small, 0, 2).unwrap();
    let p = tmp.path().join("traj.svg");
    plot::render(&fig, &p).unwrap();
    let s = read_svg(&p);
    let dots: usize = fig.series_with(Mark::Dots).map(|s| s.points.len()).sum();
    let legend = fig
        .series_with(Mark::Dots)
        .filter(|s| s.legend.is_some())
        .count();
    assert_eq!(dots, 2 * 3 * 41);
    assert_eq!(s.matches("<circle").count(), dots + legend);
    assert!(
        s.contains(&format!(">\n{}\n</text>", fig.title)),
        "title missing"
    );
    // Heatmap cells carry their values as text.
    let fig = plot::heatmap(&f.small, None, None, "rmse", &[]).unwrap();
    let p = tmp.path().join("heat.svg");
    plot::render(&fig, &p).unwrap();
    let s = read_svg(&p);
    for c in &fig.series[0].points {
        let label = plot::render::fmt_value(c.value.unwrap());
        assert!(
            s.contains(&format!(">\n{label}\n</text>")),
            "cell value {label} not in the SVG"
        );
    }
    // Extinction: one big dot per point, one per legend entry.
    let fig = plot::extinction(&f.extinct, None, &[]).unwrap();
    let p = tmp.path().join("ext.svg");
    plot::render(&fig, &p).unwrap();
    let s = read_svg(&p);
    assert_eq!(
        s.matches("<circle").count(),
        fig.n_points() + fig.series.len()
    );
}

#[test]
fn errors_name_the_problem() {
    let f = fixture();
    let tmp = out_dir();
    let msg = |r: Result<plot::Figure, Error>| r.unwrap_err().to_string();

    let e = msg(plot::trajectories(&tmp.path().join("nope"), 0, 5));
    assert!(e.contains("no such folder"), "{e}");
    let e = msg(plot::trajectories(&f.small_no_ts, 0, 5));
    assert!(
        e.contains("timeseries.parquet") && e.contains("--timeseries"),
        "{e}"
    );
    let e = msg(plot::band(&f.small, 9, BandMethod::Se));
    assert!(e.contains("cell 9") && e.contains("0..=3"), "{e}");
    let e = msg(plot::heatmap(&f.small, Some("init.M"), None, "rmse", &[]));
    assert!(
        e.contains("`init.M` is not a grid axis")
            && e.contains("`control.method`")
            && e.contains("`init.counts`"),
        "{e}"
    );
    let e = msg(plot::heatmap(&f.small, None, None, "rmsd", &[]));
    assert!(
        e.contains("`rmsd`") && e.contains("rmse_late") && e.contains("rmse_of_mean"),
        "{e}"
    );
    let e = msg(plot::heatmap(&f.dense, None, None, "rmse", &[]));
    assert!(e.contains("needs two grid axes"), "{e}");
    let e = msg(plot::heatmap(
        &f.small,
        None,
        None,
        "rmse",
        &["control.method=exact".into()],
    ));
    assert!(e.contains("extrande, frozen"), "{e}");
    let e = msg(plot::heatmap(
        &f.small,
        None,
        None,
        "rmse",
        &["control.method".into()],
    ));
    assert!(e.contains("KEY=VALUE"), "{e}");
    let e = msg(plot::extinction(&f.dense, None, &[]));
    assert!(e.contains("no grid axis"), "{e}");

    // A missing column.
    let bad = tmp.path().join("bad");
    std::fs::create_dir_all(&bad).unwrap();
    let df = read_parquet(&f.small.join("timeseries.parquet")).unwrap();
    let mut df = df.select(["cell_id", "t", "task", "count"]).unwrap();
    write_parquet(&bad.join("timeseries.parquet"), &mut df, None).unwrap();
    let e = plot::trajectories(&bad, 0, 5).unwrap_err();
    assert!(matches!(e, Error::Table { .. }));
    assert!(e.to_string().contains("missing column `replicate`"), "{e}");

    // A network sweep has no tasks.
    let net = sweep(NETWORK, &tmp.path().join("net"), true);
    let e = msg(plot::trajectories(&net, 0, 5));
    assert!(e.contains("task model"), "{e}");

    // An unknown output format, before any work.
    let mut args = PlotArgs::new(&f.small, Kind::Band);
    args.out = Some(tmp.path().join("x.jpg"));
    let e = plot::run(&args).unwrap_err().to_string();
    assert!(e.contains(".jpg") && e.contains(".png or .svg"), "{e}");
    assert!(!tmp.path().join("x.jpg").exists());
}

#[test]
fn failed_trials_are_named_in_the_band_and_the_heatmap() {
    // max_events = 30 fails most trials part way (their timeseries stop):
    // the heatmap's mean of the survivors and the band's late points say
    // how few trials they stand on.
    let spec = r#"replicates = 8
seed = 5
t_end = 20.0
dt_out = 0.5
max_events = 30
[model]
preset = "example1"
[init]
N = 42
[control]
gains = { "10" = 0.03, "12" = 0.003, "20" = 0.0225, "21" = 0.006 }
gain_units = "per_pair"
[grid]
"control.method" = ["extrande", "frozen"]
"init.N" = [42, 44]
"#;
    let dir = out_dir();
    let out = sweep(spec, &dir.path().join("failed"), true);
    let fig = plot::band(&out, 0, BandMethod::Se).unwrap();
    let b = fig.series_with(Mark::Band).next().unwrap();
    let legend = b.legend.as_ref().unwrap();
    assert!(legend.contains("as few as"), "{legend}");
    let h = plot::heatmap(&out, None, None, "rmse", &[]).unwrap();
    assert!(
        h.notes
            .iter()
            .any(|n| n.contains("average only their finite values")),
        "{:?}",
        h.notes
    );
}

#[test]
fn lna_intervals_count_only_the_trials_that_did_not_fail() {
    // max_events = 455 fails about half the trials of N = 500 (409 to 498
    // events to t_end) and none of N = 20: the variance at t_end is over
    // the trials that reached it, and so is its interval.
    let spec = r#"replicates = 30
seed = 9
t_end = 1.0
dt_out = 0.25
lna = true
max_events = 455
[model]
preset = "example1"
exploration = { epsilon = 0.5 }
[init]
N = 20
[ssa]
floor = "off"
[grid]
"init.N" = [20, 500]
"#;
    let dir = out_dir();
    let out = sweep(spec, &dir.path().join("lna_failed"), false);
    let summary = read_parquet(&out.join("summary.parquet")).unwrap();
    let n = f64_col(&summary, "n").unwrap();
    let failed = f64_col(&summary, "n_failed").unwrap();
    assert!(
        failed.iter().any(|&f| f > 0.0) && failed.iter().zip(&n).all(|(f, n)| f + 2.0 <= *n),
        "some trials fail, at least two of each cell do not: {failed:?} of {n:?}"
    );
    let fig = plot::grid::lna_variance(&out, Some("init.N"), &[]).unwrap();
    let sim = fig
        .series
        .iter()
        .find(|s| s.name == "task 1: simulated")
        .unwrap();
    for p in &sim.points {
        let cell = p.x as usize;
        let ok = n[cell] - failed[cell];
        let half = p.hi.unwrap() - p.y;
        let want = 1.96 * p.y * (2.0 / (ok - 1.0)).sqrt();
        assert!(
            (half - want).abs() <= 1e-9 * want.max(1.0),
            "cell {cell}: half-width {half}, want {want} from {ok} trials that did not fail"
        );
    }
}
