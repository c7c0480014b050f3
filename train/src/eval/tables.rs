//! The printed tables, in the paper's layout: minADE / minFDE / RMSE at 1..5 s per dataset
//! (Table I) and ADE / FDE at 5 s per collision group (Tables III and IV), SHRP2 also per
//! crash / near-crash / safe. Every table is in the paper's convention
//! ([`Convention::Paper`]); Table I is printed again in the per-horizon-minimum convention,
//! each labelled.
use crate::eval::stage::SummaryRow;
use crate::metrics::Convention;
use std::fmt::Write;

/// Window groups, in the second table's column order (those without windows are left out):
/// `all`, then the label and scenario groups.
pub(crate) const GROUPS: [&str; 7] = [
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

/// Where a table's rows are looked up: the rows of one convention.
struct Rows<'a> {
    rows: &'a [SummaryRow],
    convention: Convention,
}

impl<'a> Rows<'a> {
    fn find(
        &self,
        method: &str,
        dataset: &str,
        group: &str,
        horizon_s: usize,
    ) -> Option<&'a SummaryRow> {
        self.rows.iter().find(|r| {
            r.convention == self.convention
                && r.method == method
                && r.dataset == dataset
                && r.group == group
                && r.horizon_s == horizon_s
        })
    }
}

/// What each convention's Table I says of itself.
fn table_one_title(convention: Convention) -> &'static str {
    match convention {
        Convention::Paper => {
            "Table I (the paper's convention): minADE / minFDE (m) of the one mode per window with the least summed displacement over 5 s; RMSE (m) of the most probable mode"
        }
        Convention::PerHorizonMin => {
            "Table I (per-horizon minimum): minADE / minFDE (m) each a separate minimum over modes at the horizon; RMSE (m) of the most probable mode"
        }
    }
}

/// How a column's cells are aligned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Align {
    /// Left (names).
    Left,
    /// Right (figures).
    Right,
}

/// One grid of a table: a header row and body rows of cells, each column with its alignment
/// and the least width its text cells are padded to.
#[derive(Debug, Clone, PartialEq)]
pub struct Grid {
    /// Each column's alignment and least width (characters).
    pub columns: Vec<(Align, usize)>,
    /// The header's cells.
    pub header: Vec<String>,
    /// The body's rows of cells.
    pub rows: Vec<Vec<String>>,
}

/// One of the paper's tables: its title (what it shows, in which convention) and its grids
/// (Table I has one; Tables III/IV one per dataset). The one home of the tables' content:
/// [`Table::text`] prints it, the report (`crate::eval::report`) writes it as HTML.
#[derive(Debug, Clone, PartialEq)]
pub struct Table {
    /// The title line.
    pub title: String,
    /// The grids, in order.
    pub grids: Vec<Grid>,
}

impl Grid {
    fn line(&self, cells: &[String], out: &mut String) {
        for (k, cell) in cells.iter().enumerate() {
            let (align, width) = self.columns.get(k).copied().unwrap_or((Align::Left, 0));
            if k > 0 {
                out.push(' ');
            }
            let _ = match align {
                Align::Left => write!(out, "{cell:<width$}"),
                Align::Right => write!(out, "{cell:>width$}"),
            };
        }
        out.push('\n');
    }
}

impl Table {
    /// The table as the terminal shows it: the title, then each grid's header and rows, cells
    /// padded to their columns' widths.
    pub fn text(&self) -> String {
        let mut out = format!("{}\n", self.title);
        for grid in &self.grids {
            grid.line(&grid.header, &mut out);
            for row in &grid.rows {
                grid.line(row, &mut out);
            }
        }
        out
    }
}

/// The paper's tables for `rows` (methods in their order of appearance, the baselines last):
/// Table I in each convention, then Tables III/IV (the paper's convention).
pub fn paper_tables(rows: &[SummaryRow]) -> Vec<Table> {
    // Models first (in their order of appearance), then the baselines.
    let mut methods = ordered(rows.iter().map(|r| r.method.clone()));
    methods.sort_by_key(|m| crate::kinematic::Baseline::parse(m).is_some());
    let mut datasets = ordered(rows.iter().map(|r| r.dataset.clone()));
    // `all` last, and only when it adds something (several datasets).
    datasets.retain(|d| d != "all");
    if datasets.len() > 1 {
        datasets.push("all".into());
    }
    let width = methods.iter().map(|m| m.len()).max().unwrap_or(6).max(6);
    let mut tables = Vec::new();
    for convention in Convention::ALL {
        let table = Rows { rows, convention };
        let mut grid = Grid {
            columns: vec![(Align::Left, 8), (Align::Left, width), (Align::Right, 7)],
            header: vec!["dataset".into(), "method".into(), "windows".into()],
            rows: Vec::new(),
        };
        for t in 1..=5 {
            grid.columns.push((Align::Right, 17));
            grid.header.push(format!("{t} s"));
        }
        for ds in &datasets {
            for m in &methods {
                let Some(first) = table.find(m, ds, "all", 1) else {
                    continue;
                };
                let mut row = vec![ds.clone(), m.clone(), first.windows.to_string()];
                for t in 1..=5 {
                    row.push(table.find(m, ds, "all", t).map_or("-".to_string(), |r| {
                        format!("{:.2}/{:.2}/{:.2}", r.min_ade_m, r.min_fde_m, r.rmse_m)
                    }));
                }
                grid.rows.push(row);
            }
        }
        tables.push(Table {
            title: table_one_title(convention).to_string(),
            grids: vec![grid],
        });
    }
    let table = Rows {
        rows,
        convention: Convention::Paper,
    };
    let mut groups_table = Table {
        title: "Tables III/IV (the paper's convention): minADE / minFDE at 5 s (m) per group (windows in brackets)".into(),
        grids: Vec::new(),
    };
    for ds in &datasets {
        let groups: Vec<&str> = GROUPS
            .iter()
            .copied()
            .filter(|g| methods.iter().any(|m| table.find(m, ds, g, 5).is_some()))
            .collect();
        let mut grid = Grid {
            columns: vec![(Align::Left, 8), (Align::Left, width)],
            header: vec![ds.clone(), "method".into()],
            rows: Vec::new(),
        };
        for g in &groups {
            let n = methods
                .iter()
                .find_map(|m| table.find(m, ds, g, 5))
                .map_or(0, |r| r.windows);
            grid.columns.push((Align::Right, 22));
            grid.header.push(format!("{g} [{n}]"));
        }
        for m in &methods {
            if table.find(m, ds, "all", 5).is_none() {
                continue;
            }
            let mut row = vec![String::new(), m.clone()];
            for g in &groups {
                row.push(table.find(m, ds, g, 5).map_or("-".to_string(), |r| {
                    format!("{:.2}/{:.2}", r.min_ade_m, r.min_fde_m)
                }));
            }
            grid.rows.push(row);
        }
        groups_table.grids.push(grid);
    }
    tables.push(groups_table);
    tables
}

/// The paper's tables for `rows` ([`paper_tables`]) as text, a blank line between tables.
///
/// ```
/// use rhp_train::metrics::Convention;
/// use rhp_train::eval::stage::SummaryRow;
/// use rhp_train::eval::tables::format_tables;
/// let rows: Vec<SummaryRow> = (1..=5)
///     .map(|t| SummaryRow {
///         method: "cv".into(), dataset: "highD".into(), group: "all".into(),
///         convention: Convention::Paper, windows: 10, horizon_s: t,
///         min_ade_m: 0.1 * t as f64, min_fde_m: 0.2 * t as f64, rmse_m: 0.3 * t as f64,
///         rmse_best_mode_m: 0.4 * t as f64,
///     })
///     .collect();
/// let text = format_tables(&rows);
/// assert!(text.contains("0.50/1.00/1.50"));
/// assert!(text.contains("the paper's convention"));
/// ```
pub fn format_tables(rows: &[SummaryRow]) -> String {
    paper_tables(rows)
        .iter()
        .map(Table::text)
        .collect::<Vec<_>>()
        .join("\n")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(method: &str, dataset: &str, group: &str, t: usize, v: f64) -> SummaryRow {
        SummaryRow {
            method: method.into(),
            dataset: dataset.into(),
            group: group.into(),
            convention: Convention::Paper,
            windows: 3,
            horizon_s: t,
            min_ade_m: v,
            min_fde_m: 2.0 * v,
            rmse_m: 3.0 * v,
            rmse_best_mode_m: 4.0 * v,
        }
    }

    /// Each Table I reads its own convention's rows, and says which it is.
    #[test]
    fn each_table_is_in_its_labelled_convention() {
        let mut rows = Vec::new();
        for t in 1..=5 {
            rows.push(row("rhp", "highD", "all", t, 1.0));
            rows.push(SummaryRow {
                convention: Convention::PerHorizonMin,
                min_fde_m: 0.5,
                ..row("rhp", "highD", "all", t, 1.0)
            });
        }
        let text = format_tables(&rows);
        let (paper, rest) = text.split_once("Table I (per-horizon minimum)").unwrap();
        assert!(
            paper.starts_with("Table I (the paper's convention)"),
            "{text}"
        );
        assert!(paper.contains("1.00/2.00/3.00") && !paper.contains("1.00/0.50/3.00"));
        let per_h = rest.split("Tables III/IV").next().unwrap();
        assert!(per_h.contains("1.00/0.50/3.00") && !per_h.contains("1.00/2.00/3.00"));
        // The group table is the paper's.
        let groups = text.split("Tables III/IV").nth(1).unwrap();
        assert!(groups.contains("1.00/2.00"), "{text}");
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
