//! The printed tables, in the paper's layout: minADE / minFDE / RMSE at 1..5 s per dataset
//! (Table I) and ADE / FDE at 5 s per collision group (Tables III and IV), SHRP2 also per
//! crash / near-crash / safe.
use crate::eval::stage::SummaryRow;
use std::fmt::Write;

/// Group columns of the second table, in order (those without windows are left out).
const GROUPS: [&str; 7] = [
    "all",
    "collision_in_5s",
    "collision_in_10s",
    "non_collision",
    "crash",
    "near_crash",
    "safe",
];

fn ordered<T: Clone + PartialEq>(items: impl Iterator<Item = T>) -> Vec<T> {
    let mut out: Vec<T> = Vec::new();
    for i in items {
        if !out.contains(&i) {
            out.push(i);
        }
    }
    out
}

fn find<'a>(
    rows: &'a [SummaryRow],
    method: &str,
    dataset: &str,
    group: &str,
    horizon_s: usize,
) -> Option<&'a SummaryRow> {
    rows.iter().find(|r| {
        r.method == method && r.dataset == dataset && r.group == group && r.horizon_s == horizon_s
    })
}

/// Both tables for `rows` (methods in their order of appearance), as text.
///
/// ```
/// use rhp_train::eval::stage::SummaryRow;
/// use rhp_train::eval::tables::format_tables;
/// let rows: Vec<SummaryRow> = (1..=5)
///     .map(|t| SummaryRow {
///         method: "cv".into(), dataset: "highD".into(), group: "all".into(), windows: 10,
///         horizon_s: t, min_ade_m: 0.1 * t as f64, min_fde_m: 0.2 * t as f64, rmse_m: 0.3 * t as f64,
///     })
///     .collect();
/// let text = format_tables(&rows);
/// assert!(text.contains("0.50/1.00/1.50"));
/// ```
pub fn format_tables(rows: &[SummaryRow]) -> String {
    // Models first (in their order of appearance), then the baselines.
    let mut methods = ordered(rows.iter().map(|r| r.method.clone()));
    methods.sort_by_key(|m| crate::eval::baselines::Baseline::parse(m).is_some());
    let mut datasets = ordered(rows.iter().map(|r| r.dataset.clone()));
    // `all` last, and only when it adds something (several datasets).
    datasets.retain(|d| d != "all");
    if datasets.len() > 1 {
        datasets.push("all".into());
    }
    let width = methods.iter().map(|m| m.len()).max().unwrap_or(6).max(6);
    let mut out = String::new();
    let _ = writeln!(out, "Table I: minADE / minFDE / RMSE (m) at each horizon");
    let _ = write!(
        out,
        "{:<8} {:<width$} {:>7}",
        "dataset", "method", "windows"
    );
    for t in 1..=5 {
        let _ = write!(out, " {:>17}", format!("{t} s"));
    }
    out.push('\n');
    for ds in &datasets {
        for m in &methods {
            let Some(first) = find(rows, m, ds, "all", 1) else {
                continue;
            };
            let _ = write!(out, "{ds:<8} {m:<width$} {:>7}", first.windows);
            for t in 1..=5 {
                let cell = find(rows, m, ds, "all", t).map_or("-".to_string(), |r| {
                    format!("{:.2}/{:.2}/{:.2}", r.min_ade_m, r.min_fde_m, r.rmse_m)
                });
                let _ = write!(out, " {cell:>17}");
            }
            out.push('\n');
        }
    }
    let _ = writeln!(
        out,
        "\nTables III/IV: ADE / FDE at 5 s (m) per group (windows in brackets)"
    );
    for ds in &datasets {
        let groups: Vec<&str> = GROUPS
            .iter()
            .copied()
            .filter(|g| methods.iter().any(|m| find(rows, m, ds, g, 5).is_some()))
            .collect();
        let _ = write!(out, "{:<8} {:<width$}", ds, "method");
        for g in &groups {
            let n = methods
                .iter()
                .find_map(|m| find(rows, m, ds, g, 5))
                .map_or(0, |r| r.windows);
            let _ = write!(out, " {:>22}", format!("{g} [{n}]"));
        }
        out.push('\n');
        for m in &methods {
            if find(rows, m, ds, "all", 5).is_none() {
                continue;
            }
            let _ = write!(out, "{:<8} {m:<width$}", "");
            for g in &groups {
                let cell = find(rows, m, ds, g, 5).map_or("-".to_string(), |r| {
                    format!("{:.2}/{:.2}", r.min_ade_m, r.min_fde_m)
                });
                let _ = write!(out, " {cell:>22}");
            }
            out.push('\n');
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(method: &str, dataset: &str, group: &str, t: usize, v: f64) -> SummaryRow {
        SummaryRow {
            method: method.into(),
            dataset: dataset.into(),
            group: group.into(),
            windows: 3,
            horizon_s: t,
            min_ade_m: v,
            min_fde_m: 2.0 * v,
            rmse_m: 3.0 * v,
        }
    }

    #[test]
    fn layout_has_every_method_dataset_and_group() {
        let mut rows = Vec::new();
        for m in ["rhp", "cv"] {
            for ds in ["highD", "SHRP2", "all"] {
                for t in 1..=5 {
                    rows.push(row(m, ds, "all", t, t as f64));
                }
            }
            rows.push(row(m, "SHRP2", "crash", 5, 9.0));
        }
        let text = format_tables(&rows);
        assert!(text.contains("5.00/10.00/15.00"), "{text}");
        assert!(text.contains("crash [3]"), "{text}");
        assert!(text.contains("9.00/18.00"), "{text}");
        // highD has no crash group: its group header lacks it.
        let highd_header = text
            .lines()
            .find(|l| l.starts_with("highD") && l.contains("method"))
            .unwrap();
        assert!(!highd_header.contains("crash"), "{highd_header}");
        // Table I: one line per dataset and method, `all` last.
        let table1: Vec<&str> = text
            .lines()
            .take_while(|l| !l.is_empty())
            .filter(|l| l.contains(" rhp "))
            .collect();
        assert_eq!(table1.len(), 3, "{text}");
        assert!(table1[2].starts_with("all"), "{text}");
    }
}
