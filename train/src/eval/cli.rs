//! The `rhp-eval` command: evaluate a run (default), draw one window (`plot`), or print the
//! tables of several runs side by side (`compare`, the ablation table).
use crate::error::{Error, Result};
use crate::eval::baselines::Baseline;
use crate::eval::column;
use crate::eval::metrics::window_metrics;
use crate::eval::plots::{self, Figure, WindowPlot};
use crate::eval::stage::{
    EvalOptions, EvalReport, SummaryRow, WindowParts, eval_dir, read_summary, run, window_parts,
};
use crate::inference::Checkpoint;
use arrow::array::{
    AsArray, FixedSizeListArray, Float64Array, Int32Array, Int64Array, StringArray,
};
use arrow::datatypes::Float32Type;
use std::path::{Path, PathBuf};

/// Arguments of `rhp-eval`.
#[derive(Debug, Clone, clap::Parser)]
#[command(
    name = "rhp-eval",
    about = "Evaluate a trained RHP run and the kinematic baselines on a split: predictions, metrics, summary tables and plots",
    subcommand_negates_reqs = true,
    args_conflicts_with_subcommands = true,
    after_help = "Examples:\n  rhp-eval --store store --run rhp-highd                      # test split, best model, cv + ca\n  rhp-eval plot --store store --run rhp-highd --window highD/01/123/450\n  rhp-eval compare --store store --runs rhp-highd,a-highd     # the ablation table\n  rhp-eval seeds --store store --set rhp=rhp-s0,rhp-s1,rhp-s2 --set a=a-s0,a-s1,a-s2   # mean +- std over seeds"
)]
pub struct EvalArgs {
    /// `plot` or `compare` (without one: evaluate).
    #[command(subcommand)]
    pub command: Option<EvalCommand>,
    /// The evaluation's arguments.
    #[command(flatten)]
    pub eval: RunArgs,
}

/// The subcommands.
#[derive(Debug, Clone, clap::Subcommand)]
pub enum EvalCommand {
    /// Draw one window's predictions (after an evaluation of its split).
    Plot(PlotArgs),
    /// Print the tables of several evaluated runs side by side.
    Compare(CompareArgs),
    /// Mean and spread over seeds: each method a set of runs that differ only in `--seed`.
    Seeds(crate::eval::seeds::SeedsArgs),
}

/// Arguments of an evaluation.
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// The store folder.
    #[arg(long, default_value = "store")]
    pub store: PathBuf,
    /// Run name (`store/runs/<RUN>/`).
    #[arg(long, required = true)]
    pub run: Option<String>,
    /// Split to evaluate: test, val or train.
    #[arg(long, default_value = "test")]
    pub split: String,
    /// Comma-separated datasets to evaluate on [default: the run's training datasets].
    #[arg(long, value_delimiter = ',')]
    pub datasets: Option<Vec<String>>,
    /// Which model of the run: `best` (lowest validation loss) or `last`.
    #[arg(long, default_value = "best")]
    pub checkpoint: String,
    /// Comma-separated baselines evaluated beside the model (`cv`, `ca`; empty for none).
    #[arg(long, default_value = "cv,ca", value_delimiter = ',')]
    pub baselines: Vec<String>,
    /// Windows per forward pass.
    #[arg(long, default_value_t = 256)]
    pub batch: usize,
    /// Backend: `cpu`, or `wgpu` / `cuda` with the cargo feature of the same name.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// The model's operations on the CPU: `fused` (its own kernels) or `burn` (the composed
    /// operations every other backend runs).
    #[arg(long, value_enum, default_value = "fused")]
    pub kernels: crate::fused::Kernels,
    /// Windows drawn as prediction plots (a seeded sample, half with a collision label).
    #[arg(long, default_value_t = 6)]
    pub plot_windows: usize,
    /// Write no plots.
    #[arg(long)]
    pub no_plots: bool,
    /// Seed of the plotted windows' sample.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Refuse at once (exit code 1) when another evaluation of the run and split holds the lock.
    #[arg(long)]
    pub no_wait: bool,
    /// Print the summary rows as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Arguments of `rhp-eval plot`.
#[derive(Debug, Clone, clap::Args)]
pub struct PlotArgs {
    /// The store folder.
    #[arg(long, default_value = "store")]
    pub store: PathBuf,
    /// Run name.
    #[arg(long)]
    pub run: String,
    /// Split whose evaluation holds the window.
    #[arg(long, default_value = "test")]
    pub split: String,
    /// The window: `dataset/recording/ego_id/t0_frame` (as in `metrics.parquet`).
    #[arg(long)]
    pub window: String,
}

/// Arguments of `rhp-eval compare`.
#[derive(Debug, Clone, clap::Args)]
pub struct CompareArgs {
    /// The store folder.
    #[arg(long, default_value = "store")]
    pub store: PathBuf,
    /// Comma-separated evaluated runs (their baselines are shown once, from the first run).
    #[arg(long, value_delimiter = ',', required = true)]
    pub runs: Vec<String>,
    /// Split.
    #[arg(long, default_value = "test")]
    pub split: String,
    /// Print the rows as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

/// What a command did, for `main` to print.
#[derive(Debug)]
pub enum Outcome {
    /// An evaluation (done or skipped).
    Evaluated(EvalReport),
    /// Plot files written.
    Plotted(Vec<PathBuf>),
    /// Rows of several runs.
    Compared(Vec<SummaryRow>),
    /// Rows over seeds.
    Seeds(Vec<crate::eval::seeds::SeedRow>),
}

impl RunArgs {
    /// The evaluation options these arguments give.
    pub fn options(&self) -> Result<EvalOptions> {
        let checkpoint = match self.checkpoint.as_str() {
            "best" => Checkpoint::Best,
            "last" => Checkpoint::Last,
            other => {
                return Err(Error::Input(format!(
                    "--checkpoint `{other}`: expected `best` or `last`"
                )));
            }
        };
        let mut baselines = Vec::new();
        for b in self.baselines.iter().filter(|b| !b.is_empty()) {
            let parsed = Baseline::parse(b).ok_or_else(|| {
                Error::Input(format!("--baselines: unknown baseline `{b}` (cv, ca)"))
            })?;
            if !baselines.contains(&parsed) {
                baselines.push(parsed);
            }
        }
        Ok(EvalOptions {
            store: self.store.clone(),
            run: self
                .run
                .clone()
                .ok_or_else(|| Error::Input("--run is required".into()))?,
            split: self.split.clone(),
            datasets: self.datasets.clone(),
            checkpoint,
            baselines,
            batch: self.batch,
            device: self.device.clone(),
            plot_windows: self.plot_windows,
            plots: !self.no_plots,
            seed: self.seed,
            wait_for_lock: !self.no_wait,
        })
    }
}

/// Runs the command.
pub fn run_command(args: &EvalArgs) -> Result<Outcome> {
    match &args.command {
        None => {
            crate::fused::set_kernels(args.eval.kernels);
            Ok(Outcome::Evaluated(run(&args.eval.options()?)?))
        }
        Some(EvalCommand::Plot(p)) => Ok(Outcome::Plotted(plot_window(p)?)),
        Some(EvalCommand::Compare(c)) => Ok(Outcome::Compared(compare(c)?)),
        Some(EvalCommand::Seeds(s)) => Ok(Outcome::Seeds(crate::eval::seeds::seeds(s)?)),
    }
}

/// The summary rows of several runs: each run's own model rows, and the baselines once.
pub fn compare(args: &CompareArgs) -> Result<Vec<SummaryRow>> {
    let mut rows: Vec<SummaryRow> = Vec::new();
    for (k, run) in args.runs.iter().enumerate() {
        let path = eval_dir(&args.store, run, &args.split).join("summary.parquet");
        if !path.exists() {
            return Err(Error::Input(format!(
                "{}: no evaluation (run rhp-eval --run {run} --split {})",
                path.display(),
                args.split
            )));
        }
        rows.extend(
            read_summary(&path)?
                .into_iter()
                .filter(|r| r.method == *run || (k == 0 && Baseline::parse(&r.method).is_some())),
        );
    }
    Ok(rows)
}

/// A parsed window key.
struct Key<'a> {
    dataset: &'a str,
    recording: &'a str,
    ego_id: i64,
    t0_frame: i64,
}

fn parse_key(s: &str) -> Result<Key<'_>> {
    let parts: Vec<&str> = s.split('/').collect();
    let bad = || {
        Error::Input(format!(
            "--window `{s}`: expected dataset/recording/ego_id/t0_frame (as in metrics.parquet)"
        ))
    };
    if parts.len() != 4 {
        return Err(bad());
    }
    Ok(Key {
        dataset: parts[0],
        recording: parts[1],
        ego_id: parts[2].parse().map_err(|_| bad())?,
        t0_frame: parts[3].parse().map_err(|_| bad())?,
    })
}

/// `rhp-eval plot`: reads the window's predictions from the evaluation and its history from
/// the windows files, and draws it into the evaluation's `plots/`.
pub fn plot_window(args: &PlotArgs) -> Result<Vec<PathBuf>> {
    let key = parse_key(&args.window)?;
    let dir = eval_dir(&args.store, &args.run, &args.split);
    let pred_path = dir.join("predictions.parquet");
    if !pred_path.exists() {
        return Err(Error::Input(format!(
            "{}: no evaluation (run rhp-eval --run {} --split {} first)",
            pred_path.display(),
            args.run,
            args.split
        )));
    }
    let modes = read_modes(&pred_path, &args.run, &key)?;
    if modes.is_empty() {
        return Err(Error::Input(format!(
            "{}: no predictions of window {} by {}",
            pred_path.display(),
            args.window,
            args.run
        )));
    }
    let (hist, nbrs, truth) = read_window(&args.store, &args.split, &key)?.ok_or_else(|| {
        Error::Input(format!(
            "window {} is not in the windows files",
            args.window
        ))
    })?;
    let paths: Vec<Vec<[f64; 2]>> = modes.iter().map(|m| m.0.clone()).collect();
    let probs: Vec<f64> = modes.iter().map(|m| m.1).collect();
    let m = window_metrics(&paths, &probs, &truth);
    let plot = WindowPlot {
        key: args.window.clone(),
        ego_history: hist,
        neighbour_histories: nbrs,
        truth,
        modes,
        min_ade_fde_5s: (m.min_ade[4], m.min_fde[4]),
    };
    let stem = dir
        .join("plots")
        .join(format!("window-{}", args.window.replace('/', "_")));
    plots::save(&stem, Figure::Window(&plot))
}

type Path2 = Vec<[f64; 2]>;

/// The modes (agent-frame positions, probability) of one window by `method`.
fn read_modes(path: &Path, method: &str, key: &Key) -> Result<Vec<(Path2, f64)>> {
    let bad = |m: String| Error::Read {
        path: path.to_path_buf(),
        message: m,
    };
    let mut modes: Vec<(i32, Path2, f64)> = Vec::new();
    for b in rhp_schemas::parquet_io::read_checked(path, &rhp_schemas::evaluation::predictions())? {
        let s = |n: &str| column::<StringArray>(&b, n).map_err(bad);
        let i = |n: &str| column::<Int64Array>(&b, n).map_err(bad);
        let list = |n: &str| column::<FixedSizeListArray>(&b, n).map_err(bad);
        let (m, ds, rec) = (s("method")?, s("dataset")?, s("recording")?);
        let (ego, frame) = (i("ego_id")?, i("t0_frame")?);
        let mode = column::<Int32Array>(&b, "mode").map_err(bad)?;
        let prob = column::<Float64Array>(&b, "probability").map_err(bad)?;
        let (mx, my) = (list("mu_x")?, list("mu_y")?);
        for r in 0..b.num_rows() {
            if m.value(r) != method
                || ds.value(r) != key.dataset
                || rec.value(r) != key.recording
                || ego.value(r) != key.ego_id
                || frame.value(r) != key.t0_frame
            {
                continue;
            }
            let xs = mx.value(r);
            let ys = my.value(r);
            let (xs, ys) = match (
                xs.as_primitive_opt::<Float32Type>(),
                ys.as_primitive_opt::<Float32Type>(),
            ) {
                (Some(x), Some(y)) => (x.clone(), y.clone()),
                _ => return Err(bad("`mu_x` / `mu_y` are not f32 lists".into())),
            };
            let pts = (0..xs.len().min(ys.len()))
                .map(|s| [xs.value(s) as f64, ys.value(s) as f64])
                .collect();
            modes.push((mode.value(r), pts, prob.value(r)));
        }
    }
    modes.sort_by_key(|m| m.0);
    Ok(modes.into_iter().map(|m| (m.1, m.2)).collect())
}

/// The ego history, the neighbours' histories and the ego future of one window.
fn read_window(store: &Path, split: &str, key: &Key) -> Result<Option<WindowParts>> {
    let files = crate::data::WindowFiles::discover(store, &[key.dataset.to_string()])?;
    let n = files.neighbours;
    for path in &files.files {
        for b in rhp_schemas::parquet_io::read_checked(path, &rhp_schemas::features::windows(n))? {
            let bad = |m: String| Error::Read {
                path: path.clone(),
                message: m,
            };
            let chunk = crate::data::Chunk::from_batch(&b, split, n).map_err(bad)?;
            let splits = column::<StringArray>(&b, "split").map_err(bad)?;
            let rec = column::<StringArray>(&b, "recording").map_err(bad)?;
            let i = |n: &str| column::<Int64Array>(&b, n).map_err(bad);
            let (ego, frame) = (i("ego_id")?, i("t0_frame")?);
            // Chunk rows are the split's rows in batch order.
            let rows = (0..b.num_rows()).filter(|r| splits.value(*r) == split);
            for (k, r) in rows.enumerate() {
                if rec.value(r) != key.recording
                    || ego.value(r) != key.ego_id
                    || frame.value(r) != key.t0_frame
                {
                    continue;
                }
                return Ok(Some(window_parts(&chunk, k, n)));
            }
        }
    }
    Ok(None)
}
