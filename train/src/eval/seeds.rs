//! `rhp-eval seeds`: the spread over seeds. Each method is a set of evaluated runs that differ
//! only in `--seed`; every summary value (per dataset, group, convention and horizon) becomes
//! its mean and sample standard deviation over the set, printed as Table I and Tables III/IV
//! with `mean +- std`, and written as the `seed_summary` artifact.
use crate::error::{Error, Result};
use crate::eval::stage::{SummaryRow, read_run_summary};
use crate::kinematic::Baseline;
use crate::metrics::Convention;
use arrow::array::{ArrayRef, Float64Array, Int32Array, Int64Array, RecordBatch, StringArray};
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write;
use std::path::PathBuf;
use std::sync::Arc;

/// Options of `rhp-eval seeds`.
#[derive(Debug, Clone)]
pub struct SeedsOptions {
    /// The store folder.
    pub store: PathBuf,
    /// Split.
    pub split: String,
    /// A method and its runs each, `LABEL=RUN,RUN,...`. The baselines of the first set's
    /// first run are shown once.
    pub sets: Vec<String>,
    /// Write the rows as Parquet (`seed_summary`) to this file.
    pub out: Option<PathBuf>,
}

/// One value over the seeds of a method.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SeedRow {
    /// The set's label (or a baseline's name).
    pub method: String,
    /// Runs in the set.
    pub runs: usize,
    /// Dataset or `all`.
    pub dataset: String,
    /// Group.
    pub group: String,
    /// Convention of the minADE / minFDE.
    pub convention: Convention,
    /// Horizon (s).
    pub horizon_s: usize,
    /// Windows in the group (the same in every run of the set).
    pub windows: u64,
    /// `min_ade_m`, `min_fde_m`, `rmse_m` or `rmse_best_mode_m`.
    pub metric: &'static str,
    /// Mean over the runs (m).
    pub mean: f64,
    /// Sample standard deviation over the runs (m; 0 for one run).
    pub std: f64,
}

/// Mean and sample standard deviation.
fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = if v.len() > 1 {
        v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    (mean, var.sqrt())
}

/// A summary column read off a row.
type MetricOf = fn(&SummaryRow) -> f64;

const METRICS: [(&str, MetricOf); 4] = [
    ("min_ade_m", |r| r.min_ade_m),
    ("min_fde_m", |r| r.min_fde_m),
    ("rmse_m", |r| r.rmse_m),
    ("rmse_best_mode_m", |r| r.rmse_best_mode_m),
];

/// The seed rows of labelled sets of summary rows: `sets[k] = (label, rows of each run)`, each
/// run's rows filtered to its own method.
pub fn aggregate(sets: &[(String, Vec<Vec<SummaryRow>>)]) -> Result<Vec<SeedRow>> {
    let mut out = Vec::new();
    for (label, runs) in sets {
        type Key = (String, String, &'static str, usize);
        let mut cells: BTreeMap<Key, (u64, Vec<&SummaryRow>)> = BTreeMap::new();
        for rows in runs {
            for r in rows {
                let key = (
                    r.dataset.clone(),
                    r.group.clone(),
                    r.convention.name(),
                    r.horizon_s,
                );
                let cell = cells.entry(key).or_insert((r.windows, Vec::new()));
                if cell.0 != r.windows {
                    return Err(Error::Input(format!(
                        "set {label}: {} / {} has {} windows in one run and {} in another: the runs were not evaluated on the same windows",
                        r.dataset, r.group, cell.0, r.windows
                    )));
                }
                cell.1.push(r);
            }
        }
        for ((dataset, group, convention, horizon_s), (windows, rows)) in cells {
            if rows.len() != runs.len() {
                continue; // a group some run lacks (it cannot: same windows); keep it out
            }
            for (metric, get) in METRICS {
                let values: Vec<f64> = rows.iter().map(|r| get(r)).collect();
                let (mean, std) = mean_std(&values);
                out.push(SeedRow {
                    method: label.clone(),
                    runs: runs.len(),
                    dataset: dataset.clone(),
                    group: group.clone(),
                    convention: Convention::parse(convention).unwrap_or(Convention::Paper),
                    horizon_s,
                    windows,
                    metric,
                    mean,
                    std,
                });
            }
        }
    }
    Ok(out)
}

/// Reads the sets of `args` from the store and aggregates them.
pub fn seeds(args: &SeedsOptions) -> Result<Vec<SeedRow>> {
    let mut sets = Vec::new();
    for (k, set) in args.sets.iter().enumerate() {
        // Run names hold no `=`; a label may (`rhp:form=risk_gate=off`).
        let (label, runs) = set
            .rsplit_once('=')
            .ok_or_else(|| Error::Input(format!("--set `{set}`: expected LABEL=RUN,RUN,...")))?;
        let runs: Vec<&str> = runs
            .split(',')
            .map(str::trim)
            .filter(|r| !r.is_empty())
            .collect();
        if label.is_empty() || runs.is_empty() {
            return Err(Error::Input(format!(
                "--set `{set}`: expected LABEL=RUN,RUN,..."
            )));
        }
        let mut per_run = Vec::new();
        let mut baselines: BTreeMap<String, Vec<SummaryRow>> = BTreeMap::new();
        for (i, run) in runs.iter().enumerate() {
            let rows = read_run_summary(&args.store, run, &args.split)?;
            if k == 0 && i == 0 {
                for r in rows.iter().filter(|r| Baseline::parse(&r.method).is_some()) {
                    baselines
                        .entry(r.method.clone())
                        .or_default()
                        .push(r.clone());
                }
            }
            per_run.push(rows.into_iter().filter(|r| r.method == *run).collect());
        }
        sets.push((label.to_string(), per_run));
        if k == 0 {
            // The baselines are deterministic: one "run" each.
            for (name, rows) in baselines {
                sets.push((name, vec![rows]));
            }
        }
    }
    let rows = aggregate(&sets)?;
    if let Some(out) = &args.out {
        write_seed_rows(out, &rows)?;
    }
    Ok(rows)
}

fn write_seed_rows(path: &std::path::Path, rows: &[SeedRow]) -> Result<()> {
    let artifact = rhp_schemas::evaluation::seed_summary();
    let schema = Arc::new(artifact.schema());
    let s = |f: fn(&SeedRow) -> &str| -> ArrayRef {
        Arc::new(StringArray::from_iter_values(rows.iter().map(f)))
    };
    let f = |f: fn(&SeedRow) -> f64| -> ArrayRef {
        Arc::new(Float64Array::from_iter_values(rows.iter().map(f)))
    };
    let columns: Vec<ArrayRef> = vec![
        s(|r| &r.method),
        Arc::new(Int64Array::from_iter_values(
            rows.iter().map(|r| r.runs as i64),
        )),
        s(|r| &r.dataset),
        s(|r| &r.group),
        s(|r| r.convention.name()),
        Arc::new(Int32Array::from_iter_values(
            rows.iter().map(|r| r.horizon_s as i32),
        )),
        Arc::new(Int64Array::from_iter_values(
            rows.iter().map(|r| r.windows as i64),
        )),
        s(|r| r.metric),
        f(|r| r.mean),
        f(|r| r.std),
    ];
    let batch = RecordBatch::try_new(schema.clone(), columns)
        .map_err(|e| Error::Internal(e.to_string()))?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| Error::io(dir.to_path_buf(), source))?;
    }
    rhp_schemas::runtime::parquet_io::write_batches(
        path,
        &schema,
        &[batch],
        &rhp_schemas::runtime::parquet_io::WriteOptions::default(),
    )?;
    Ok(())
}

/// Table I (the paper's convention, `mean +- std` over seeds) per dataset and Tables III/IV
/// (minADE / minFDE at 5 s per group), as text.
pub fn format_seed_tables(rows: &[SeedRow]) -> String {
    let find = |m: &str, ds: &str, g: &str, t: usize, metric: &str| {
        rows.iter().find(|r| {
            r.method == m
                && r.dataset == ds
                && r.group == g
                && r.horizon_s == t
                && r.metric == metric
                && r.convention == Convention::Paper
        })
    };
    let pm =
        |r: Option<&SeedRow>| r.map_or("-".to_string(), |r| format!("{:.2}+-{:.2}", r.mean, r.std));
    let mut methods: Vec<&str> = Vec::new();
    let mut datasets: Vec<&str> = Vec::new();
    for r in rows {
        if !methods.contains(&r.method.as_str()) {
            methods.push(&r.method);
        }
        if r.dataset != "all" && !datasets.contains(&r.dataset.as_str()) {
            datasets.push(&r.dataset);
        }
    }
    let width = methods.iter().map(|m| m.len()).max().unwrap_or(6).max(6);
    let mut out = String::new();
    let _ = writeln!(
        out,
        "Table I over seeds (the paper's convention; mean +- std over the runs of each method): minADE / minFDE / RMSE (m)"
    );
    for ds in &datasets {
        let _ = writeln!(out, "{ds}");
        let _ = write!(out, "  {:<width$} {:>5}", "method", "runs");
        for t in 1..=5 {
            let _ = write!(out, " {:>32}", format!("{t} s"));
        }
        out.push('\n');
        for m in &methods {
            let Some(first) = find(m, ds, "all", 1, "min_ade_m") else {
                continue;
            };
            let _ = write!(out, "  {m:<width$} {:>5}", first.runs);
            for t in 1..=5 {
                let cell = format!(
                    "{}/{}/{}",
                    pm(find(m, ds, "all", t, "min_ade_m")),
                    pm(find(m, ds, "all", t, "min_fde_m")),
                    pm(find(m, ds, "all", t, "rmse_m"))
                );
                let _ = write!(out, " {cell:>32}");
            }
            out.push('\n');
        }
    }
    let _ = writeln!(
        out,
        "\nTables III/IV over seeds (the paper's convention): minADE / minFDE at 5 s (m) per group"
    );
    for ds in &datasets {
        let mut groups: Vec<&str> = Vec::new();
        for r in rows.iter().filter(|r| r.dataset == *ds) {
            if !groups.contains(&r.group.as_str()) {
                groups.push(&r.group);
            }
        }
        let _ = writeln!(out, "{ds}");
        for g in groups {
            let Some(n) = methods
                .iter()
                .find_map(|m| find(m, ds, g, 5, "min_ade_m"))
                .map(|r| r.windows)
            else {
                continue;
            };
            let _ = write!(out, "  {:<24}", format!("{g} [{n}]"));
            for m in &methods {
                if let Some(ade) = find(m, ds, g, 5, "min_ade_m") {
                    let _ = write!(
                        out,
                        " {m}: {}/{}",
                        pm(Some(ade)),
                        pm(find(m, ds, g, 5, "min_fde_m"))
                    );
                }
            }
            out.push('\n');
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(method: &str, t: usize, ade: f64, windows: u64) -> SummaryRow {
        SummaryRow {
            method: method.into(),
            dataset: "highD".into(),
            group: "all".into(),
            convention: Convention::Paper,
            windows,
            horizon_s: t,
            min_ade_m: ade,
            min_fde_m: 2.0 * ade,
            rmse_m: 3.0 * ade,
            rmse_best_mode_m: 4.0 * ade,
        }
    }

    #[test]
    fn mean_and_sample_std_over_the_runs() {
        let runs: Vec<Vec<SummaryRow>> = [("r0", 1.0), ("r1", 2.0), ("r2", 4.0)]
            .iter()
            .map(|(run, v)| (1..=5).map(|t| row(run, t, *v, 10)).collect())
            .collect();
        let out = aggregate(&[("rhp".into(), runs)]).unwrap();
        let ade = out
            .iter()
            .find(|r| r.metric == "min_ade_m" && r.horizon_s == 5)
            .unwrap();
        // mean 7/3; sample variance ((1-7/3)^2 + (2-7/3)^2 + (4-7/3)^2) / 2 = 7/3.
        assert!((ade.mean - 7.0 / 3.0).abs() < 1e-12);
        assert!((ade.std - (7.0f64 / 3.0).sqrt()).abs() < 1e-12);
        let fde = out
            .iter()
            .find(|r| r.metric == "min_fde_m" && r.horizon_s == 5)
            .unwrap();
        assert!((fde.mean - 14.0 / 3.0).abs() < 1e-12);
        assert_eq!((ade.runs, ade.windows), (3, 10));
        let text = format_seed_tables(&out);
        assert!(text.contains("2.33+-1.53/4.67+-3.06/7.00+-4.58"), "{text}");
    }

    #[test]
    fn runs_on_different_windows_are_refused() {
        let runs = vec![vec![row("r0", 5, 1.0, 10)], vec![row("r1", 5, 2.0, 11)]];
        let err = aggregate(&[("rhp".into(), runs)]).unwrap_err();
        assert!(
            err.to_string()
                .contains("not evaluated on the same windows"),
            "{err}"
        );
    }
}
