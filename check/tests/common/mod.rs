//! The stage settings both end-to-end tests of rhp-check build their stores with.
use rhp_schemas::enums::{Dataset, Split};
use std::path::Path;

/// rhp-features over the highD tracks of `store`, a window every 5 steps.
pub fn features_config(store: &Path) -> rhp_features::stage::FeaturesConfig {
    let mut f = rhp_features::stage::FeaturesConfig::new(store);
    f.datasets = vec![Dataset::HighD];
    f.stride = 5;
    f
}

/// rhp-cluster over the highD training windows of `store`: k = 4, one initialisation, seed 1.
pub fn cluster_options(store: &Path) -> rhp_cluster::ClusterOptions {
    rhp_cluster::ClusterOptions {
        store: store.to_path_buf(),
        datasets: vec![Dataset::HighD],
        split: Split::Train,
        kmeans: rhp_cluster::kmeans::KMeansConfig {
            k: 4,
            inits: 1,
            seed: 1,
            ..Default::default()
        },
        max_windows: 100_000,
        name: None,
        export: None,
        wait_for_lock: true,
    }
}
