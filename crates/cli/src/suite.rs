//! `grasptta bench suite`, `bench check` and `bench plot`: the benchmarks CI runs, compared with
//! a committed baseline as ratios over calibration kernels timed in the same run, and their
//! history.
//!
//! A figure's time alone says as much about the machine as about the code, so each is divided
//! by the time of a calibration kernel of the same kind (a faer GEMM for the networks and the
//! MANO layer, a scalar chain for the geometry and the whole pipeline) measured in the same
//! process. On another machine of a similar kind the ratios stay close; a code change that
//! slows a figure moves its ratio.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use anyhow::{bail, Context as _, Result};
use candle_core::{DType, Device, Var};
use clap::Args;
use grasptta::{grasps_of, read_object, Pipeline, RunSettings};
use grasptta_geometry::query::MeshQuery;
use grasptta_mano::ManoParams;
use grasptta_metrics::report::{write_curves_png, Curve, CurveAxes};
use grasptta_metrics::{MetricsConfig, ObjectContext};
use grasptta_tta::{Mode, TtaConfig};
use serde::{Deserialize, Serialize};

/// The version of the run format below; `bench check` refuses runs of another.
const SCHEMA: u32 = 1;

/// Grasps per object in the pipeline figures, as `generate --grasps 20`.
const GRASPS: usize = 20;

/// Options of `bench suite`.
#[derive(Args)]
pub struct SuiteArgs {
    /// The meshes `generate` is timed on (metres); the first also gives the object preparation
    /// and metrics figures. Defaults: three meshes of the hard set that are slow in different
    /// ways (many open parts, the most triangles, closed but large).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "data/hard/cactus.ply,data/hard/thermometer.ply,data/hard/teapot.ply"
    )]
    meshes: Vec<PathBuf>,
    /// A name for the run in the history (CI gives the commit).
    #[arg(long, default_value = "")]
    label: String,
    /// Also write the run, as JSON, to this file.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Append the run to this history (JSON lines; `bench plot` draws it).
    #[arg(long)]
    history: Option<PathBuf>,
    /// Print the run as one JSON line instead of a table.
    #[arg(long)]
    json: bool,
}

/// Options of `bench check`.
#[derive(Args)]
pub struct CheckArgs {
    /// Runs written by `bench suite --out`; with several, each figure's fastest counts (a figure
    /// fails only when it is over the tolerance in every run).
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// The run it is compared with.
    #[arg(long, default_value = "bench/baseline.json")]
    baseline: PathBuf,
    /// Largest rise of a figure's ratio, as a fraction (0.25: 25 % slower).
    #[arg(long, default_value_t = 0.25)]
    tolerance: f64,
    /// The largest rise when the baseline was measured on another CPU: the ratios carry over
    /// between machines only roughly, so only gross regressions fail there.
    #[arg(long, default_value_t = 1.0)]
    other_cpu_tolerance: f64,
}

/// Options of `bench plot`.
#[derive(Args)]
pub struct PlotArgs {
    /// The history (JSON lines of runs).
    #[arg(long, default_value = "bench/history.jsonl")]
    history: PathBuf,
    /// The run each figure is shown relative to.
    #[arg(long, default_value = "bench/baseline.json")]
    baseline: PathBuf,
    /// The PNG written.
    #[arg(long, default_value = "bench/history.png")]
    out: PathBuf,
}

/// The calibration kernel a figure is divided by.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Kernel {
    /// A 1024 × 1024 × 1024 f32 GEMM (faer, every thread): the networks and the MANO layer.
    Gemm,
    /// A dependent chain of 2²⁰ `atan2` and square roots (one thread):
    /// geometry and the whole pipeline, whose time goes to tree queries and winding numbers.
    Scalar,
}

impl Kernel {
    fn name(self) -> &'static str {
        match self {
            Kernel::Gemm => "gemm",
            Kernel::Scalar => "scalar",
        }
    }
}

/// One timed figure of a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Figure {
    /// What was timed (stable across runs: `bench check` matches figures by name).
    pub name: String,
    /// Its median wall time, milliseconds.
    pub ms: f64,
    /// The kernel it is divided by.
    pub kernel: Kernel,
    /// The kernel's time beside it, milliseconds.
    pub kernel_ms: f64,
    /// `ms` over the kernel's time in the same run: what `bench check` compares.
    pub ratio: f64,
}

/// One run of the suite: what `bench suite --out` writes and `bench/history.jsonl` holds one
/// per line.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SuiteRun {
    /// [`SCHEMA`].
    pub schema: u32,
    /// The name given with `--label` (CI: the commit).
    pub label: String,
    /// When it ran, seconds since 1970-01-01 UTC.
    pub unix_time: u64,
    /// `release` or `debug`: runs of different builds are not compared.
    pub profile: String,
    /// Worker threads (rayon's pool).
    pub threads: usize,
    /// The processor ([`cpu_id`]): `bench check` holds runs on another one to a wider tolerance.
    #[serde(default)]
    pub cpu: String,
    /// The figures, in the order they ran.
    pub figures: Vec<Figure>,
    /// The whole suite's wall time, seconds.
    pub seconds: f64,
}

impl SuiteRun {
    /// Reads a run written by `bench suite --out`.
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read '{}'", path.display()))?;
        let run: SuiteRun = serde_json::from_str(&text)
            .with_context(|| format!("'{}' is not a run of `grasptta bench suite`", path.display()))?;
        run.check_schema(path)?;
        Ok(run)
    }

    fn check_schema(&self, path: &Path) -> Result<()> {
        if self.schema != SCHEMA {
            bail!(
                "'{}' has benchmark format {}, this grasptta writes {SCHEMA}: rerun `grasptta bench suite`",
                path.display(),
                self.schema
            );
        }
        Ok(())
    }
}

/// The processor as `/proc/cpuinfo` names it (model, family, model number, whether it has
/// AVX-512), or the architecture where there is no such file.
pub fn cpu_id() -> String {
    let Ok(info) = std::fs::read_to_string("/proc/cpuinfo") else {
        return std::env::consts::ARCH.to_string();
    };
    let field = |key: &str| {
        info.lines()
            .find(|l| l.split(':').next().is_some_and(|k| k.trim() == key))
            .and_then(|l| l.split_once(':'))
            .map_or("?", |(_, v)| v.trim())
    };
    let avx512 = field("flags").split_whitespace().any(|f| f == "avx512f");
    format!(
        "{} (family {}, model {}{})",
        field("model name"),
        field("cpu family"),
        field("model"),
        if avx512 { ", AVX-512" } else { "" }
    )
}

/// The fastest of `repeats` runs of `f`, milliseconds. Noise only lengthens a run, and the
/// first (cold) run is one of them, so no separate warm-up is needed when `repeats` > 1.
fn fastest_ms(repeats: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    let mut best = f64::INFINITY;
    for _ in 0..repeats.max(1) {
        let start = Instant::now();
        f()?;
        best = best.min(start.elapsed().as_secs_f64() * 1e3);
    }
    Ok(best)
}

/// The calibration kernels' inputs, made once.
struct Calibration {
    a: faer::Mat<f32>,
    b: faer::Mat<f32>,
    c: faer::Mat<f32>,
}

impl Calibration {
    fn new() -> Self {
        let n = 1024;
        Calibration {
            a: faer::Mat::from_fn(n, n, |i, j| ((i * 7 + j * 3) % 13) as f32 - 6.0),
            b: faer::Mat::from_fn(n, n, |i, j| ((i * 5 + j * 11) % 17) as f32 - 8.0),
            c: faer::Mat::zeros(n, n),
        }
    }

    /// The kernel's time now (the fastest of a few runs), milliseconds.
    fn time(&mut self, kernel: Kernel) -> Result<f64> {
        match kernel {
            Kernel::Gemm => fastest_ms(5, || {
                faer::linalg::matmul::matmul(
                    self.c.as_mut(),
                    faer::Accum::Replace,
                    self.a.as_ref(),
                    self.b.as_ref(),
                    1.0,
                    faer::Par::rayon(0),
                );
                std::hint::black_box(&self.c);
                Ok(())
            }),
            // Each step waits on the last: the transcendental, latency-bound arithmetic of
            // winding numbers and tree queries. A walk through memory was tried and dropped:
            // its time varied 1.8× from run to run on a shared machine.
            Kernel::Scalar => fastest_ms(3, || {
                let (mut x, mut acc) = (0.5f64, 0f64);
                for k in 0..1u64 << 20 {
                    let y = (x + (k & 15) as f64).atan2(1.0 + x).sqrt();
                    acc += y;
                    x = 0.999 * y;
                }
                std::hint::black_box(acc);
                Ok(())
            }),
        }
    }
}

/// The figures as they are measured, each reported on standard error as it comes (the suite
/// takes a minute or two).
struct Figures {
    calibration: Calibration,
    list: Vec<Figure>,
}

impl Figures {
    /// Times one figure: `f` returns its milliseconds, and the figure's kernel is timed just
    /// before and just after it (the faster counts), so that a machine whose speed drifts
    /// during the suite moves both alike. A figure timed again keeps its lowest ratio.
    fn measure(&mut self, name: String, kernel: Kernel, f: impl FnOnce() -> Result<f64>) -> Result<()> {
        let before = self.calibration.time(kernel)?;
        let ms = f()?;
        let kernel_ms = before.min(self.calibration.time(kernel)?);
        eprintln!("bench: {name:<36} {ms:>10.2} ms ({} {kernel_ms:.2} ms)", kernel.name());
        let figure = Figure {
            ratio: ms / kernel_ms,
            name,
            kernel,
            ms,
            kernel_ms,
        };
        keep_fastest(&mut self.list, figure);
        Ok(())
    }
}

/// Adds `figure` to `list`, or, when a figure of its name is there, keeps the one of lower ratio.
fn keep_fastest(list: &mut Vec<Figure>, figure: Figure) {
    match list.iter_mut().find(|f| f.name == figure.name) {
        Some(f) if figure.ratio < f.ratio => *f = figure,
        Some(_) => {}
        None => list.push(figure),
    }
}

/// A file stem as a figure name (`espresso-kettle 2.ply` → `espresso_kettle_2`).
fn figure_stem(path: &Path) -> String {
    let stem = path.file_stem().map(|s| s.to_string_lossy()).unwrap_or_default();
    stem.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() {
                c.to_ascii_lowercase()
            } else {
                '_'
            }
        })
        .collect()
}

/// Runs the suite.
pub fn suite(args: SuiteArgs) -> Result<()> {
    let suite_start = Instant::now();
    if args.meshes.is_empty() {
        bail!("--meshes needs at least one mesh");
    }
    let meshes = args
        .meshes
        .iter()
        .map(|p| read_object(p, None).map_err(|e| anyhow::anyhow!("{}", e.chain())))
        .collect::<Result<Vec<_>>>()?;
    let mut figures = Figures {
        calibration: Calibration::new(),
        list: Vec::new(),
    };
    let config = TtaConfig::measured(Mode::Offline);
    let pipeline = Pipeline::bundled(Mode::Offline).map_err(|e| anyhow::anyhow!("{}", e.chain()))?;
    let first = figure_stem(&args.meshes[0]);
    let settings = RunSettings {
        grasps: GRASPS,
        ..RunSettings::default()
    };
    let mut adapter = pipeline.adapter(config)?;
    let mut hands = Vec::new();
    // In rounds, one mesh's `generate` each: the short figures are timed again in every round
    // and their fastest counts, so that a slow spell of a shared machine (seconds long) spoils
    // one sample, not the figure. `generate` runs once per mesh (10-20 s: single runs vary by
    // a few per cent), the networks warm.
    for (path, mesh) in args.meshes.iter().zip(&meshes) {
        mano_figures(&pipeline, &mut figures)?;
        network_figures(&pipeline, config, &meshes[0], &mut figures)?;
        figures.measure(format!("object_preparation_{first}"), Kernel::Scalar, || {
            fastest_ms(1, || {
                ObjectContext::new(&meshes[0], MetricsConfig::default())?;
                Ok(())
            })
        })?;
        let name = path.display().to_string();
        figures.measure(
            format!("generate_{}_k{GRASPS}", figure_stem(path)),
            Kernel::Scalar,
            || {
                fastest_ms(1, || {
                    let grasps = grasps_of(&pipeline, &mut adapter, &name, mesh, &settings, &mut None)
                        .map_err(|e| anyhow::anyhow!("{}", e.chain()))?;
                    if hands.is_empty() {
                        hands = grasps.hands;
                    }
                    Ok(())
                })
            },
        )?;
    }
    // The first mesh's grasps, once, on a fresh preparation (not timed): evaluating fills the
    // solid grid where the hands reach, which a second pass over the same hands would find done.
    let ctx = ObjectContext::new(&meshes[0], MetricsConfig::default())?;
    let fingers = &pipeline.model().fingers;
    let one_thread = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    figures.measure(format!("metrics_per_grasp_{first}_one_thread"), Kernel::Scalar, || {
        let ms = fastest_ms(1, || {
            one_thread.install(|| {
                hands
                    .iter()
                    .try_for_each(|hand| ctx.evaluate(hand, Some(fingers)).map(drop))
            })?;
            Ok(())
        })?;
        Ok(ms / hands.len() as f64)
    })?;

    let run = SuiteRun {
        schema: SCHEMA,
        label: args.label,
        unix_time: SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs()),
        profile: if cfg!(debug_assertions) { "debug" } else { "release" }.to_string(),
        threads: rayon::current_num_threads(),
        cpu: cpu_id(),
        figures: figures.list,
        seconds: suite_start.elapsed().as_secs_f64(),
    };
    if let Some(out) = &args.out {
        std::fs::write(out, serde_json::to_string_pretty(&run)? + "\n")
            .with_context(|| format!("cannot write '{}'", out.display()))?;
    }
    if let Some(history) = &args.history {
        let mut file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(history)
            .with_context(|| format!("cannot open '{}'", history.display()))?;
        writeln!(file, "{}", serde_json::to_string(&run)?)
            .with_context(|| format!("cannot append to '{}'", history.display()))?;
    }
    if args.json {
        say!("{}", serde_json::to_string(&run)?);
    } else {
        say!(
            "{} build, {} threads on {}, {:.0} s",
            run.profile,
            run.threads,
            run.cpu,
            run.seconds
        );
        say!(
            "{:<38} {:>10} {:>8} {:>10} {:>10}",
            "figure",
            "ms",
            "kernel",
            "kernel ms",
            "ratio"
        );
        for f in &run.figures {
            say!(
                "{:<38} {:>10.2} {:>8} {:>10.2} {:>10.3}",
                f.name,
                f.ms,
                f.kernel.name(),
                f.kernel_ms,
                f.ratio
            );
        }
    }
    Ok(())
}

/// The MANO layer (the bundled hand, reference options) at B = 32 and 256, forward and
/// forward + backward.
fn mano_figures(pipeline: &Pipeline, figures: &mut Figures) -> Result<()> {
    use grasptta_mano::reference_layout as l;
    let layer = pipeline.layer();
    for b in [32usize, 256] {
        let rows: Vec<f32> = (0..b * l::LEN)
            .map(|i| ((i * 37 % 101) as f32 / 101.0 - 0.5) * 0.6)
            .collect();
        let params = Var::from_tensor(&candle_core::Tensor::from_vec(rows, (b, l::LEN), &Device::Cpu)?)?;
        let p = ManoParams::from_reference_vector(params.as_tensor())?;
        if b == 32 {
            figures.measure(format!("mano_forward_b{b}"), Kernel::Gemm, || {
                fastest_ms(10, || {
                    layer.forward(&p)?;
                    Ok(())
                })
            })?;
        }
        figures.measure(format!("mano_forward_backward_b{b}"), Kernel::Gemm, || {
            fastest_ms(10, || {
                let out = layer.forward(&p)?;
                (out.vertices.sqr()?.sum_all()? + out.joints.sum_all()?)?.backward()?;
                Ok(())
            })
        })?;
    }
    Ok(())
}

/// The GraspCVAE's prior grasps, ContactNet's map of them and one offline TTA iteration, for
/// K = 20 grasps of `mesh` placed as `generate` places it.
fn network_figures(
    pipeline: &Pipeline,
    config: TtaConfig,
    mesh: &grasptta_geometry::Mesh,
    figures: &mut Figures,
) -> Result<()> {
    let placed = pipeline
        .frame()
        .place(mesh, pipeline.points(), 0, DType::F32, &Device::Cpu)?;
    let query = MeshQuery::new(&placed.mesh)?;
    let mut adapter = pipeline.adapter(config)?;
    let mut prior = None;
    figures.measure(format!("cvae_prior_k{GRASPS}"), Kernel::Gemm, || {
        fastest_ms(4, || {
            prior = Some(adapter.prior(&placed.points, GRASPS, 0)?);
            Ok(())
        })
    })?;
    let hands = pipeline.layer().forward(&prior.expect("drawn above").before)?;
    let points = placed.points.repeat(GRASPS)?;
    figures.measure(format!("contactnet_map_k{GRASPS}"), Kernel::Gemm, || {
        fastest_ms(4, || {
            pipeline.contactnet().contact_map(&points, &hands)?;
            Ok(())
        })
    })?;
    // One iteration: the difference of 11 and 1 over 10, so that the prior and the setup drop out.
    let adapt = |iterations: usize| -> Result<f64> {
        let mut adapter = pipeline.adapter(TtaConfig { iterations, ..config })?;
        fastest_ms(2, || {
            adapter.adapt(&placed.points, Some(&[&query]), GRASPS, 0)?;
            Ok(())
        })
    };
    // Scalar: most of a step is L_depth's inside tests, and its time followed the GEMM's less
    // than the chain's.
    figures.measure(format!("tta_offline_step_k{GRASPS}"), Kernel::Scalar, || {
        Ok((adapt(11)? - adapt(1)?) / 10.0)
    })?;
    Ok(())
}

/// One figure's comparison with the baseline.
#[derive(Debug, PartialEq)]
pub struct Change {
    /// The figure.
    pub name: String,
    /// Its ratio in the baseline, if it is there.
    pub baseline: Option<f64>,
    /// Its ratio in the run, if it is there.
    pub run: Option<f64>,
}

impl Change {
    /// The run's ratio over the baseline's, minus one (0.3: 30 % slower), when both have it.
    pub fn rise(&self) -> Option<f64> {
        Some(self.run? / self.baseline? - 1.0)
    }
}

/// Every figure of either run, the baseline's first in order.
pub fn changes(baseline: &SuiteRun, run: &SuiteRun) -> Vec<Change> {
    let ratio = |r: &SuiteRun, name: &str| r.figures.iter().find(|f| f.name == name).map(|f| f.ratio);
    let mut names: Vec<&str> = baseline.figures.iter().map(|f| f.name.as_str()).collect();
    for f in &run.figures {
        if !names.contains(&f.name.as_str()) {
            names.push(&f.name);
        }
    }
    names
        .into_iter()
        .map(|name| Change {
            name: name.to_string(),
            baseline: ratio(baseline, name),
            run: ratio(run, name),
        })
        .collect()
}

/// What fails a check: every figure slower than the baseline by more than `tolerance`, and every
/// baseline figure the run lacks, each as a sentence naming it.
pub fn regressions(changes: &[Change], tolerance: f64) -> Vec<String> {
    changes
        .iter()
        .filter_map(|c| match (c.baseline, c.run, c.rise()) {
            (Some(_), None, _) => Some(format!("{}: in the baseline but not in the run", c.name)),
            (_, _, Some(r)) if r > tolerance => Some(format!(
                "{}: {:.0} % slower than the baseline (ratio {:.4} against {:.4}; tolerance {:.0} %)",
                c.name,
                100.0 * r,
                c.run.unwrap_or(f64::NAN),
                c.baseline.unwrap_or(f64::NAN),
                100.0 * tolerance
            )),
            _ => None,
        })
        .collect()
}

/// Why two runs cannot be compared, if they cannot.
fn incomparable(baseline: &SuiteRun, run: &SuiteRun) -> Option<String> {
    if baseline.profile != run.profile {
        return Some(format!(
            "the baseline is of a {} build and the run of a {} build: compare release builds (`cargo run --release -- bench suite`)",
            baseline.profile, run.profile
        ));
    }
    if baseline.threads != run.threads {
        return Some(format!(
            "the baseline ran on {} threads and the run on {}: set RAYON_NUM_THREADS={} for the run",
            baseline.threads, run.threads, baseline.threads
        ));
    }
    None
}

/// Each figure at its lowest ratio over `runs` (the first run's metadata), or why the runs
/// cannot be taken together.
pub fn fastest_of(runs: &[SuiteRun]) -> Result<SuiteRun, String> {
    let (first, rest) = runs.split_first().ok_or("no runs")?;
    let mut best = first.clone();
    for run in rest {
        if let Some(why) = incomparable(first, run) {
            return Err(why);
        }
        for f in &run.figures {
            keep_fastest(&mut best.figures, f.clone());
        }
    }
    Ok(best)
}

/// Runs `bench check`.
pub fn check(args: CheckArgs) -> Result<()> {
    for (flag, t) in [
        ("--tolerance", args.tolerance),
        ("--other-cpu-tolerance", args.other_cpu_tolerance),
    ] {
        if !(t.is_finite() && t > 0.0) {
            bail!("{flag} must be a positive fraction, got {t}");
        }
    }
    let runs = args
        .runs
        .iter()
        .map(|p| SuiteRun::read(p))
        .collect::<Result<Vec<_>>>()?;
    let baseline = SuiteRun::read(&args.baseline)?;
    let run = fastest_of(&runs).map_err(|why| anyhow::anyhow!("cannot take the runs together: {why}"))?;
    if let Some(why) = incomparable(&baseline, &run) {
        bail!("cannot compare the run with '{}': {why}", args.baseline.display());
    }
    let tolerance = if baseline.cpu == run.cpu {
        args.tolerance
    } else {
        say!(
            "the baseline was measured on {} and this run on {}: figures more than {:.0} % slower fail \
             (record a baseline on this CPU for the {:.0} % check: README \"Benchmarks\")",
            baseline.cpu,
            run.cpu,
            100.0 * args.other_cpu_tolerance,
            100.0 * args.tolerance
        );
        args.other_cpu_tolerance
    };
    let changes = changes(&baseline, &run);
    say!("{:<38} {:>10} {:>10} {:>8}", "figure", "baseline", "run", "change");
    for c in &changes {
        let show = |r: Option<f64>| r.map_or("-".to_string(), |r| format!("{r:.4}"));
        let rise = c.rise().map_or("new".to_string(), |r| format!("{:+.0} %", 100.0 * r));
        say!(
            "{:<38} {:>10} {:>10} {:>8}",
            c.name,
            show(c.baseline),
            show(c.run),
            rise
        );
    }
    let failed = regressions(&changes, tolerance);
    if !failed.is_empty() {
        bail!(
            "benchmark regression against '{}':\n  {}\n(if the change is meant, update the baseline: README \"Benchmarks\")",
            args.baseline.display(),
            failed.join("\n  ")
        );
    }
    say!(
        "no figure is more than {:.0} % slower than '{}'",
        100.0 * tolerance,
        args.baseline.display()
    );
    Ok(())
}

/// Each figure's ratio over the baseline's along the history: one curve per figure, x the run's
/// place in the history.
pub fn history_curves(baseline: &SuiteRun, history: &[SuiteRun]) -> Vec<Curve> {
    baseline
        .figures
        .iter()
        .map(|b| Curve {
            label: b.name.clone(),
            points: history
                .iter()
                .enumerate()
                .filter_map(|(i, r)| {
                    let f = r.figures.iter().find(|f| f.name == b.name)?;
                    Some(((i + 1) as f64, f.ratio / b.ratio))
                })
                .collect(),
        })
        .collect()
}

/// Runs `bench plot`.
pub fn plot(args: PlotArgs) -> Result<()> {
    let baseline = SuiteRun::read(&args.baseline)?;
    let text =
        std::fs::read_to_string(&args.history).with_context(|| format!("cannot read '{}'", args.history.display()))?;
    let history = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            let run: SuiteRun = serde_json::from_str(l)
                .with_context(|| format!("'{}' line {}: not a benchmark run", args.history.display(), i + 1))?;
            run.check_schema(&args.history)?;
            Ok(run)
        })
        .collect::<Result<Vec<_>>>()?;
    if history.is_empty() {
        bail!("'{}' holds no runs", args.history.display());
    }
    write_curves_png(
        &args.out,
        "Benchmark figures over the history",
        &CurveAxes {
            x_label: "Run",
            y_label: "Ratio over the baseline's (lower is faster)",
            min_span: 1.6,
        },
        &history_curves(&baseline, &history),
    )
    .map_err(|e| anyhow::anyhow!("{e}"))?;
    say!("{} runs drawn into '{}'", history.len(), args.out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(figures: &[(&str, f64)], gemm_ms: f64) -> SuiteRun {
        SuiteRun {
            schema: SCHEMA,
            label: String::new(),
            unix_time: 0,
            profile: "release".into(),
            threads: 2,
            cpu: "test CPU".into(),
            figures: figures
                .iter()
                .map(|&(name, ms)| Figure {
                    name: name.into(),
                    ms,
                    kernel: Kernel::Gemm,
                    kernel_ms: gemm_ms,
                    ratio: ms / gemm_ms,
                })
                .collect(),
            seconds: 1.0,
        }
    }

    #[test]
    fn a_figure_slower_than_the_tolerance_fails_by_name_and_a_faster_machine_does_not() {
        let baseline = run(&[("a", 10.0), ("b", 20.0)], 2.0);
        // Everything twice as fast on a machine twice as fast: ratios equal, nothing fails.
        assert!(regressions(&changes(&baseline, &run(&[("a", 5.0), ("b", 10.0)], 1.0)), 0.25).is_empty());
        // b 30 % slower at the same calibration: b fails, a (20 % slower) does not.
        let slow = run(&[("a", 12.0), ("b", 26.0)], 2.0);
        let failed = regressions(&changes(&baseline, &slow), 0.25);
        assert_eq!(failed.len(), 1, "{failed:?}");
        assert!(failed[0].starts_with("b: 30 % slower"), "{failed:?}");
    }

    #[test]
    fn a_missing_figure_fails_and_a_new_one_is_listed_without_failing() {
        let baseline = run(&[("a", 10.0), ("b", 20.0)], 2.0);
        let c = changes(&baseline, &run(&[("a", 10.0), ("c", 1.0)], 2.0));
        let names: Vec<&str> = c.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(names, ["a", "b", "c"]);
        assert_eq!(c[2].rise(), None);
        let failed = regressions(&c, 0.25);
        assert_eq!(failed, ["b: in the baseline but not in the run"]);
    }

    #[test]
    fn runs_of_other_builds_or_thread_counts_are_not_compared() {
        let baseline = run(&[("a", 1.0)], 1.0);
        let mut other = baseline.clone();
        other.profile = "debug".into();
        assert!(incomparable(&baseline, &other).unwrap().contains("debug build"));
        other.profile = "release".into();
        other.threads = 16;
        assert!(incomparable(&baseline, &other).unwrap().contains("RAYON_NUM_THREADS=2"));
        assert_eq!(incomparable(&baseline, &baseline), None);
    }

    #[test]
    fn several_runs_count_each_figures_fastest() {
        let slow_a = run(&[("a", 20.0), ("b", 10.0)], 1.0);
        let slow_b = run(&[("a", 10.0), ("b", 30.0), ("c", 5.0)], 1.0);
        let best = fastest_of(&[slow_a.clone(), slow_b]).unwrap();
        let ratios: Vec<(&str, f64)> = best.figures.iter().map(|f| (f.name.as_str(), f.ratio)).collect();
        assert_eq!(ratios, [("a", 10.0), ("b", 10.0), ("c", 5.0)]);
        let mut debug = slow_a.clone();
        debug.profile = "debug".into();
        assert!(fastest_of(&[slow_a, debug]).is_err());
    }

    #[test]
    fn the_history_is_drawn_relative_to_the_baseline() {
        let baseline = run(&[("a", 10.0), ("b", 20.0)], 2.0);
        let history = [run(&[("a", 10.0), ("b", 20.0)], 2.0), run(&[("a", 15.0)], 2.0)];
        let curves = history_curves(&baseline, &history);
        assert_eq!(curves[0].points, [(1.0, 1.0), (2.0, 1.5)]);
        assert_eq!(curves[1].points, [(1.0, 1.0)]);
    }

    #[test]
    fn figure_names_come_from_file_stems() {
        assert_eq!(figure_stem(Path::new("x/Espresso-Kettle 2.ply")), "espresso_kettle_2");
    }
}
