//! `rhp-features`: per-step risk and training windows from the `tracks` of a store.
use clap::Parser;
use rhp_features::stage::{FeaturesConfig, Preset, run};
use rhp_schemas::enums::{Anchors, Dataset, NeighbourSelection};
use rhp_schemas::risk::RiskParams;
use rhp_schemas::runtime::cli::RunFlags;
use std::path::PathBuf;
use std::process::ExitCode;

/// Risk potential field, per-step risk (`store/risk/`) and training windows (`store/windows/`)
/// from `store/tracks/`. Incremental: unchanged inputs and configuration are skipped.
///
/// Example: rhp-features --store store --datasets highD --neighbours 8 --radius 60 --json
/// The authors' sampling (tracks ingested at the source rate, rhp-ingest --hz 25 / --hz 10):
///          rhp-features --store store --preset paper
#[derive(Parser, Debug)]
#[command(version, about, long_about, verbatim_doc_comment)]
struct Args {
    /// The store root.
    #[arg(long, default_value = "store")]
    store: PathBuf,
    /// Datasets to process, comma-separated (default: every dataset with tracks).
    #[arg(long, value_delimiter = ',')]
    datasets: Option<Vec<String>>,
    /// Settings preset: `default`, or `paper` (anchors on every frame, the authors' slot
    /// neighbours, N = 30); the options below override it.
    #[arg(long)]
    preset: Option<Preset>,
    /// Neighbour slots N per window [default: 8; the paper preset: 30].
    #[arg(long)]
    neighbours: Option<usize>,
    /// Radius (m) of the per-step risk and of the window neighbours.
    #[arg(long, default_value_t = 60.0, allow_negative_numbers = true)]
    radius: f64,
    /// A window every STRIDE anchors (5 Hz steps; track frames with --anchors every-frame).
    #[arg(long, default_value_t = 1)]
    stride: usize,
    /// Which frames anchor a window: `window` (every 5 Hz step) or `every-frame` (every frame
    /// of raw-rate tracks, the authors') [default: window; the paper preset: every-frame].
    #[arg(long)]
    anchors: Option<Anchors>,
    /// Neighbour selection: `nearest` (within the radius) or `paper-slots` (the authors' 6
    /// lane x ahead/behind slots of 5) [default: nearest; the paper preset: paper-slots].
    #[arg(long)]
    neighbour_selection: Option<NeighbourSelection>,
    /// How windows are stored: `dense` (every tensor), `keys` (keys and neighbour ids; the
    /// tensors assembled from the risk files when read), or `auto`: dense unless a dataset's
    /// dense files would exceed 4 GB (the paper preset on full highD), then keys. Every later
    /// stage reads either.
    #[arg(long, default_value = "auto")]
    layout: String,
    /// Risk field parameters (JSON, or TOML with a .toml extension); defaults otherwise.
    #[arg(long)]
    risk_params: Option<PathBuf>,
    #[command(flatten)]
    run: RunFlags,
}

fn main() -> ExitCode {
    let args = Args::parse();
    rhp_schemas::runtime::cli::exit("rhp-features", real_main(&args))
}

fn real_main(args: &Args) -> rhp_features::Result<i32> {
    let mut config = FeaturesConfig::new(&args.store);
    if let Some(d) = &args.datasets {
        // Names are checked by the schemas crate, as in every stage.
        config.datasets = Dataset::parse_list(d)?;
        config.datasets_explicit = true;
    }
    if let Some(p) = args.preset {
        config.apply_preset(p);
    }
    if let Some(n) = args.neighbours {
        config.neighbours = n;
    }
    if let Some(a) = args.anchors {
        config.sampling.anchors = a;
    }
    if let Some(s) = args.neighbour_selection {
        config.sampling.neighbours = s;
    }
    config.radius_m = args.radius;
    config.stride = args.stride;
    config.layout = match args.layout.as_str() {
        "auto" => None,
        other => Some(other.parse().map_err(|e: String| {
            rhp_features::Error::usage(format!("--layout: {e} (or `auto`)"))
        })?),
    };
    config.shard = args.run.shard;
    config.keep_going = args.run.keep_going;
    if let Some(p) = &args.risk_params {
        config.params = RiskParams::load(p)?;
    }
    config.validate()?;
    rhp_schemas::runtime::cli::init_threads(args.run.threads)?;
    let summary = run(&config)?;
    for line in summary.lines() {
        eprintln!("{line}");
    }
    for f in summary
        .risk
        .iter()
        .chain(&summary.windows)
        .flat_map(|s| &s.failed)
    {
        eprintln!("failed: {}: {}", f.unit, f.error);
    }
    if args.run.json {
        println!(
            "{}",
            serde_json::to_string(&summary)
                .map_err(|e| rhp_features::Error::usage(e.to_string()))?
        );
    }
    Ok(summary.exit_code())
}
