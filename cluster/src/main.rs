use clap::Parser;
use rhp_cluster::kmeans::{Engine, KMeansConfig};
use rhp_cluster::{ClusterOptions, run};
use rhp_schemas::enums::{Dataset, Split};
use std::path::PathBuf;

/// Intention trajectories: k-means over the ego futures of the training windows.
///
/// Writes STORE/intentions/NAME.parquet (one row per intention: member count, the member-mean
/// state (x, y, vx, vy) at the 5 horizon ends, the mean 25-step path). A re-run with unchanged
/// windows and configuration does nothing.
///
/// Example: rhp-cluster --store store --datasets highD --k 100 --seed 7
#[derive(Parser, Debug)]
#[command(name = "rhp-cluster", version)]
struct Args {
    /// The store root.
    #[arg(long, default_value = "store")]
    store: PathBuf,
    /// Datasets whose windows are clustered together (comma-separated).
    #[arg(long, value_delimiter = ',', default_value = "highD")]
    datasets: Vec<String>,
    /// Split whose windows are clustered.
    #[arg(long, default_value = "train")]
    split: Split,
    /// Number of intentions J.
    #[arg(long, default_value_t = 100)]
    k: usize,
    /// Seed of the sampling and the k-means++ initialisations.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Number of k-means++ initialisations (the lowest inertia is kept).
    #[arg(long, default_value_t = 4)]
    inits: usize,
    /// At most this many windows are clustered (a seeded uniform sample beyond it).
    #[arg(long, default_value_t = 1_000_000)]
    max_windows: usize,
    /// Output name; default `<datasets>-k<k>` (e.g. highD-k100).
    #[arg(long)]
    name: Option<String>,
    /// Relative tolerance (scikit-learn's tol): squared centre shift / mean feature variance.
    #[arg(long, default_value_t = 1e-4)]
    tolerance: f64,
    /// Lloyd iteration cap per initialisation.
    #[arg(long, default_value_t = 300)]
    max_iterations: usize,
    /// k-means implementation: `fast` (this crate) or `linfa` (linfa-clustering).
    #[arg(long, default_value = "fast")]
    engine: Engine,
    /// Also write the clustered vectors (n x 50 f32) as a NumPy .npy file (benchmarks).
    #[arg(long)]
    export: Option<PathBuf>,
    /// Threads of the rayon pool (default: one per core).
    #[arg(long)]
    threads: Option<usize>,
    /// Refuse at once when another run holds the lock (default: wait).
    #[arg(long)]
    no_wait: bool,
    /// Print the summary as JSON on stdout.
    #[arg(long)]
    json: bool,
}

fn main() -> std::process::ExitCode {
    let args = Args::parse();
    rhp_schemas::runtime::cli::exit("rhp-cluster", cluster(args))
}

fn cluster(args: Args) -> rhp_cluster::Result<i32> {
    rhp_schemas::runtime::cli::init_threads(args.threads)?;
    let json = args.json;
    let options = ClusterOptions {
        store: args.store,
        // Names are checked by the schemas crate, as in every stage.
        datasets: Dataset::parse_list(&args.datasets)?,
        split: args.split,
        kmeans: KMeansConfig {
            k: args.k,
            inits: args.inits,
            tolerance: args.tolerance,
            max_iterations: args.max_iterations,
            seed: args.seed,
            engine: args.engine,
        },
        max_windows: args.max_windows,
        name: args.name,
        export: args.export,
        wait_for_lock: !args.no_wait,
    };
    Ok(rhp_schemas::runtime::stage::finish(&run(&options)?, json))
}
