//! `rhp-eval report`: one self-contained HTML page of several evaluated runs,
//! `store/reports/<name>.html`: the paper's tables side by side (Table I in both conventions,
//! Tables III/IV, as [`crate::eval::tables::paper_tables`] makes them for the terminal), the
//! training curves of each run (from its `train_log.parquet`), the keys in which the runs'
//! configurations differ, each run's `config.json`, and the plots of each run's evaluation.
//!
//! Self-contained: every image is embedded as a `data:` URI (the evaluation's PNGs, the
//! training curves as SVG), nothing is fetched from elsewhere, and the page carries no date,
//! so the same runs give the same bytes (an unchanged page is not rewritten). A small inline
//! script marks on `<body>` how many images the browser loaded (`data-images`,
//! `data-images-loaded`), for the headless-browser test and any reader who asks.
use crate::error::{Error, Result};
use crate::eval::commands::{CompareOptions, compare};
use crate::eval::plots::{self, Figure, RunCurves};
use crate::eval::stage::eval_dir;
use crate::eval::tables::{Align, Table, paper_tables};
use crate::run::{LogRow, read_log};
use rhp_schemas::store::Store;
use serde_json::Value;
use std::collections::BTreeMap;
use std::fmt::Write;
use std::path::{Path, PathBuf};

/// Options of `rhp-eval report`.
#[derive(Debug, Clone)]
pub struct ReportOptions {
    /// The store folder.
    pub store: PathBuf,
    /// Evaluated runs (their baselines are shown once, from the first run).
    pub runs: Vec<String>,
    /// Split whose evaluations are reported.
    pub split: String,
    /// The page's name (`reports/<name>.html`); `None`: the runs' names joined by `+`.
    pub name: Option<String>,
}

impl ReportOptions {
    /// A report of `runs` in `store` on the test split, named after the runs.
    pub fn new(store: impl Into<PathBuf>, runs: &[&str]) -> Self {
        Self {
            store: store.into(),
            runs: runs.iter().map(|r| r.to_string()).collect(),
            split: "test".into(),
            name: None,
        }
    }
}

/// What `rhp-eval report` wrote.
#[derive(Debug, Clone)]
pub struct ReportOutcome {
    /// The page.
    pub path: PathBuf,
    /// Runs on the page.
    pub runs: usize,
    /// Images embedded (plots and training curves).
    pub images: usize,
    /// The page's size (bytes).
    pub bytes: usize,
    /// Whether the page was already there with the same content (and left as it was).
    pub unchanged: bool,
}

impl ReportOutcome {
    /// The line `rhp-eval report` prints.
    pub fn line(&self) -> String {
        format!(
            "report: {} ({} runs, {} images, {} KiB{})",
            self.path.display(),
            self.runs,
            self.images,
            self.bytes.div_ceil(1024),
            if self.unchanged { ", unchanged" } else { "" }
        )
    }
}

/// Escapes `text` for HTML element content and attribute values.
///
/// ```
/// use rhp_train::eval::report::escape;
/// assert_eq!(escape(r#"<a href="x">&'"#), "&lt;a href=&quot;x&quot;&gt;&amp;&#39;");
/// ```
pub fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// Standard base64 (RFC 4648, with padding) of `bytes`, for `data:` URIs.
///
/// ```
/// use rhp_train::eval::report::base64;
/// assert_eq!(base64(b"foobar"), "Zm9vYmFy");
/// assert_eq!(base64(b"fo"), "Zm8=");
/// ```
pub fn base64(bytes: &[u8]) -> String {
    const ALPHABET: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [
            chunk[0],
            chunk.get(1).copied().unwrap_or(0),
            chunk.get(2).copied().unwrap_or(0),
        ];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        for k in 0..4 {
            if k <= chunk.len() {
                out.push(ALPHABET[((n >> (18 - 6 * k)) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// The leaves of a JSON value by dotted path (`model.form.output`); arrays are leaves.
pub fn flatten(value: &Value) -> BTreeMap<String, Value> {
    fn walk(prefix: &str, v: &Value, out: &mut BTreeMap<String, Value>) {
        match v {
            Value::Object(map) if !map.is_empty() => {
                for (k, child) in map {
                    let path = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    walk(&path, child, out);
                }
            }
            _ => {
                out.insert(prefix.to_string(), v.clone());
            }
        }
    }
    let mut out = BTreeMap::new();
    walk("", value, &mut out);
    out
}

/// The configuration keys (dotted paths of [`flatten`]) in which `configs` differ, each with
/// every config's value (`None` where a config lacks the key), in key order.
///
/// ```
/// use rhp_train::eval::report::differing_keys;
/// let a = serde_json::json!({"epochs": 3, "model": {"variant": "rhp", "d": 64}});
/// let b = serde_json::json!({"epochs": 3, "model": {"variant": "a", "d": 64}});
/// let keys = differing_keys(&[a, b]);
/// assert_eq!(keys.len(), 1);
/// assert_eq!(keys[0].0, "model.variant");
/// ```
pub fn differing_keys(configs: &[Value]) -> Vec<(String, Vec<Option<Value>>)> {
    let flat: Vec<BTreeMap<String, Value>> = configs.iter().map(flatten).collect();
    let mut keys: Vec<&String> = flat.iter().flat_map(|f| f.keys()).collect();
    keys.sort();
    keys.dedup();
    keys.into_iter()
        .filter_map(|k| {
            let values: Vec<Option<Value>> = flat.iter().map(|f| f.get(k).cloned()).collect();
            let differ = values.iter().any(|v| v != &values[0]);
            differ.then(|| (k.clone(), values))
        })
        .collect()
}

/// A configuration value as a table cell: strings bare, other values as compact JSON,
/// shortened past `max` characters.
fn cell(value: Option<&Value>, max: usize) -> String {
    let text = match value {
        None => "(absent)".to_string(),
        Some(Value::String(s)) => s.clone(),
        Some(v) => v.to_string(),
    };
    if text.chars().count() > max {
        let head: String = text.chars().take(max).collect();
        format!("{head}…")
    } else {
        text
    }
}

/// A table of the paper's as HTML: its title, then each grid.
fn table_html(table: &Table, out: &mut String) {
    let _ = writeln!(out, "<h3>{}</h3>", escape(&table.title));
    for grid in &table.grids {
        let class = |k: usize| match grid.columns.get(k).map(|c| c.0) {
            Some(Align::Right) => " class=\"num\"",
            _ => "",
        };
        out.push_str("<table>\n<thead><tr>");
        for (k, h) in grid.header.iter().enumerate() {
            let _ = write!(out, "<th{}>{}</th>", class(k), escape(h));
        }
        out.push_str("</tr></thead>\n<tbody>\n");
        for row in &grid.rows {
            out.push_str("<tr>");
            for (k, c) in row.iter().enumerate() {
                let _ = write!(out, "<td{}>{}</td>", class(k), escape(c));
            }
            out.push_str("</tr>\n");
        }
        out.push_str("</tbody>\n</table>\n");
    }
}

/// The training curves of a run from its log rows: the training loss averaged over a window
/// of steps (about 100 points per run), the validation loss, minADE and minFDE per epoch.
pub fn curves_of(run: &str, log: &[LogRow]) -> RunCurves {
    let train: Vec<&LogRow> = log.iter().filter(|r| r.kind == "train").collect();
    let every = train.len().div_ceil(100).max(1);
    let train_loss = train
        .chunks(every)
        .map(|c| {
            let mean = c.iter().map(|r| r.terms[0]).sum::<f64>() / c.len() as f64;
            (c[c.len() - 1].step as f64, mean)
        })
        .collect();
    let val: Vec<&LogRow> = log.iter().filter(|r| r.kind == "val").collect();
    let by_epoch = |f: fn(&LogRow) -> Option<f64>| {
        val.iter()
            .filter_map(|r| f(r).map(|v| (r.epoch as f64 + 1.0, v)))
            .collect()
    };
    RunCurves {
        run: run.to_string(),
        train_loss,
        val_loss: val.iter().map(|r| (r.step as f64, r.terms[0])).collect(),
        val_min_ade_m: by_epoch(|r| r.min_ade_m),
        val_min_fde_m: by_epoch(|r| r.min_fde_m),
    }
}

/// The order plots appear in: the figures of the whole evaluation (Fig. 4, Fig. 5) before the
/// windows, each group by name.
fn plot_order(path: &Path) -> (u8, String) {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let rank = if name.starts_with("horizon-weights") {
        0
    } else if name.starts_with("ego-profile") {
        1
    } else {
        2
    };
    (rank, name)
}

/// The PNG plots of one run's evaluation (`eval/<run>/<split>/plots/*.png`), in page order.
fn run_plots(store: &Path, run: &str, split: &str) -> Result<Vec<PathBuf>> {
    let dir = eval_dir(store, run, split).join("plots");
    if !dir.is_dir() {
        return Ok(Vec::new());
    }
    let mut out = Vec::new();
    for entry in std::fs::read_dir(&dir).map_err(|source| Error::io(dir.clone(), source))? {
        let path = entry
            .map_err(|source| Error::io(dir.clone(), source))?
            .path();
        let png = path.extension().is_some_and(|e| e == "png");
        let temporary = path
            .to_string_lossy()
            .contains(rhp_schemas::runtime::atomic::TEMP_MARKER)
            || path.to_string_lossy().ends_with(".tmp.png");
        if png && !temporary && path.is_file() {
            out.push(path);
        }
    }
    out.sort_by_key(|p| plot_order(p));
    Ok(out)
}

/// A valid page name: one path component, not hidden.
fn check_name(name: &str) -> Result<()> {
    if name.is_empty() || name.starts_with('.') || name.contains(['/', '\\']) {
        return Err(Error::Input(format!(
            "--name `{name}`: a report's name is one file name (no `/`, not starting with `.`)"
        )));
    }
    Ok(())
}

/// The style sheet of the page (inline: nothing is fetched).
const STYLE: &str = "body{font-family:sans-serif;margin:2em auto;max-width:1100px;color:#111;background:#fff}\
table{border-collapse:collapse;margin:0.5em 0 1.5em;font-size:0.9em}\
th,td{border:1px solid #ccc;padding:0.2em 0.5em;text-align:left}\
th.num,td.num{text-align:right;font-variant-numeric:tabular-nums}\
thead{background:#f0f0f0}\
figure{margin:1em 0}\
img{max-width:100%;height:auto;border:1px solid #ddd}\
pre{background:#f6f6f6;padding:0.5em;overflow-x:auto;font-size:0.8em}\
code{background:#f6f6f6}";

/// The script that marks how many images loaded (see the module's docs).
const SCRIPT: &str = "window.addEventListener('load', function () {\n\
  var images = Array.prototype.slice.call(document.images);\n\
  var loaded = images.filter(function (i) { return i.complete && i.naturalWidth > 0; });\n\
  document.body.setAttribute('data-images', String(images.length));\n\
  document.body.setAttribute('data-images-loaded', String(loaded.length));\n\
});";

/// An `<img>` of `bytes` of `mime` type, with its alternative text.
fn image(mime: &str, bytes: &[u8], alt: &str, out: &mut String) {
    let _ = writeln!(
        out,
        "<img alt=\"{}\" src=\"data:{mime};base64,{}\">",
        escape(alt),
        base64(bytes)
    );
}

/// `rhp-eval report`: writes the page of `options.runs` to `store/reports/<name>.html`.
pub fn report(options: &ReportOptions) -> Result<ReportOutcome> {
    let runs: Vec<String> = options
        .runs
        .iter()
        .map(|r| r.trim().to_string())
        .filter(|r| !r.is_empty())
        .collect();
    let name = options.name.clone().unwrap_or_else(|| runs.join("+"));
    check_name(&name)?;
    // The tables' rows, as `rhp-eval compare` reads them (which also checks that every run is
    // evaluated, naming what is missing).
    let rows = compare(&CompareOptions {
        store: options.store.clone(),
        runs: runs.clone(),
        split: options.split.clone(),
    })?;
    let layout = Store::new(&options.store);
    let mut configs: Vec<Value> = Vec::new();
    let mut curves: Vec<RunCurves> = Vec::new();
    let mut no_log: Vec<&str> = Vec::new();
    for run in &runs {
        let files = layout.run_files(run);
        let path = files.config();
        let config = match std::fs::read(&path) {
            Ok(bytes) => serde_json::from_slice(&bytes).map_err(|e| Error::Read {
                path: path.clone(),
                message: format!("not JSON: {e}"),
            })?,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Value::Null,
            Err(source) => return Err(Error::io(path, source)),
        };
        configs.push(config);
        if files.log().is_file() {
            curves.push(curves_of(run, &read_log(&files.log())?));
        } else {
            no_log.push(run);
        }
    }

    let mut images = 0;
    let mut html = String::new();
    let title = format!("RHP report: {name}");
    let _ = write!(
        html,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>{}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n<h1>{}</h1>\n",
        escape(&title),
        escape(&title)
    );
    let _ = writeln!(
        html,
        "<p>Store <code>{}</code>, split <code>{}</code>; runs: {}. The baselines (cv, ca) are those of the first run's evaluation.</p>",
        escape(&options.store.display().to_string()),
        escape(&options.split),
        runs.iter()
            .map(|r| format!("<code>{}</code>", escape(r)))
            .collect::<Vec<_>>()
            .join(", ")
    );
    html.push_str("<ul>\n<li><a href=\"#tables\">The paper's tables</a></li>\n<li><a href=\"#curves\">Training curves</a></li>\n<li><a href=\"#config\">Configurations</a></li>\n<li><a href=\"#plots\">Plots</a></li>\n</ul>\n");

    html.push_str("<h2 id=\"tables\">The paper's tables</h2>\n");
    for table in paper_tables(&rows) {
        table_html(&table, &mut html);
    }

    html.push_str("<h2 id=\"curves\">Training curves</h2>\n");
    if !curves.is_empty() {
        let svg = plots::svg(Figure::Curves(&curves))?;
        image(
            "image/svg+xml",
            svg.as_bytes(),
            "training curves of the runs",
            &mut html,
        );
        images += 1;
    }
    if !no_log.is_empty() {
        let _ = writeln!(
            html,
            "<p>No training log (not trained here, e.g. imported weights): {}.</p>",
            escape(&no_log.join(", "))
        );
    }

    html.push_str("<h2 id=\"config\">Configurations</h2>\n");
    if runs.len() > 1 {
        let differing = differing_keys(&configs);
        let _ = writeln!(
            html,
            "<h3>Keys in which the runs differ ({} of them, from each run's <code>config.json</code>)</h3>",
            differing.len()
        );
        if differing.is_empty() {
            html.push_str("<p>None: the runs have the same configuration.</p>\n");
        } else {
            html.push_str("<table>\n<thead><tr><th>key</th>");
            for r in &runs {
                let _ = write!(html, "<th>{}</th>", escape(r));
            }
            html.push_str("</tr></thead>\n<tbody>\n");
            for (key, values) in &differing {
                let _ = write!(html, "<tr><td><code>{}</code></td>", escape(key));
                for v in values {
                    let _ = write!(html, "<td>{}</td>", escape(&cell(v.as_ref(), 80)));
                }
                html.push_str("</tr>\n");
            }
            html.push_str("</tbody>\n</table>\n");
        }
    }
    for (run, config) in runs.iter().zip(&configs) {
        let text = if config.is_null() {
            "(no config.json)".to_string()
        } else {
            serde_json::to_string_pretty(config).map_err(|e| Error::Internal(e.to_string()))?
        };
        let _ = writeln!(
            html,
            "<details>\n<summary>{} <code>config.json</code></summary>\n<pre>{}</pre>\n</details>",
            escape(run),
            escape(&text)
        );
    }

    html.push_str("<h2 id=\"plots\">Plots</h2>\n");
    for run in &runs {
        let _ = writeln!(html, "<h3>{}</h3>", escape(run));
        let pngs = run_plots(&options.store, run, &options.split)?;
        if pngs.is_empty() {
            html.push_str("<p>No plots (evaluated with <code>--no-plots</code>?).</p>\n");
        }
        for png in pngs {
            let bytes = std::fs::read(&png).map_err(|source| Error::io(png.clone(), source))?;
            let file = png
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            html.push_str("<figure>\n");
            image("image/png", &bytes, &file, &mut html);
            let _ = writeln!(
                html,
                "<figcaption><code>{}</code></figcaption>\n</figure>",
                escape(&png.display().to_string())
            );
            images += 1;
        }
    }
    let _ = write!(html, "<script>\n{SCRIPT}\n</script>\n</body>\n</html>\n");

    let path = layout.report(&name);
    let unchanged = std::fs::read(&path).is_ok_and(|old| old == html.as_bytes());
    if !unchanged {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(|source| Error::io(dir.to_path_buf(), source))?;
        }
        rhp_schemas::runtime::atomic::write_bytes_atomic(&path, html.as_bytes())?;
    }
    Ok(ReportOutcome {
        path,
        runs: runs.len(),
        images,
        bytes: html.len(),
        unchanged,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    /// RFC 4648's test vectors.
    #[test]
    fn base64_is_rfc_4648() {
        let cases = [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ];
        for (plain, encoded) in cases {
            assert_eq!(base64(plain.as_bytes()), encoded, "{plain}");
        }
        // Every byte value, against the 6-bit groups read back by hand.
        let bytes: Vec<u8> = (0..=255).collect();
        let text = base64(&bytes);
        let alphabet = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
        let mut bits: Vec<u8> = Vec::new();
        for c in text.trim_end_matches('=').chars() {
            let v = alphabet.find(c).unwrap() as u8;
            bits.extend((0..6).rev().map(|k| (v >> k) & 1));
        }
        let decoded: Vec<u8> = bits
            .chunks(8)
            .filter(|c| c.len() == 8)
            .map(|c| c.iter().fold(0u8, |a, b| (a << 1) | b))
            .collect();
        assert_eq!(decoded, bytes);
    }

    #[test]
    fn html_is_escaped() {
        assert_eq!(escape("a < b && c > d"), "a &lt; b &amp;&amp; c &gt; d");
        assert_eq!(escape("\"q\" 'a'"), "&quot;q&quot; &#39;a&#39;");
        assert_eq!(escape("rhp-highd 0.41/1.05"), "rhp-highd 0.41/1.05");
        // A table cell with markup in it stays text.
        let table = Table {
            title: "T <1>".into(),
            grids: vec![crate::eval::tables::Grid {
                columns: vec![(Align::Left, 4), (Align::Right, 4)],
                header: vec!["a&b".into(), "<n>".into()],
                rows: vec![vec!["<script>".into(), "1".into()]],
            }],
        };
        let mut out = String::new();
        table_html(&table, &mut out);
        assert!(out.contains("<h3>T &lt;1&gt;</h3>"), "{out}");
        assert!(
            out.contains("<th>a&amp;b</th><th class=\"num\">&lt;n&gt;</th>"),
            "{out}"
        );
        assert!(
            out.contains("<td>&lt;script&gt;</td><td class=\"num\">1</td>"),
            "{out}"
        );
        assert!(!out.contains("<script>"), "{out}");
    }

    /// Two configurations made by hand: the keys that differ are exactly those changed, with
    /// every run's value, missing keys included; equal arrays and nested equal values are not
    /// listed.
    #[test]
    fn differing_keys_of_a_hand_made_pair() {
        let a = json!({
            "epochs": 3,
            "batch": 16,
            "datasets": ["highD"],
            "model": {"variant": "rhp", "d_model": 64, "form": {"output": "residual", "sigma": "exp"}},
            "learned": null
        });
        let b = json!({
            "epochs": 3,
            "batch": 32,
            "datasets": ["highD"],
            "model": {"variant": "a", "d_model": 64, "form": {"output": "residual", "sigma": "softplus"}},
            "learned": null,
            "authors": {"lr": 0.001}
        });
        let keys = differing_keys(&[a.clone(), b]);
        let names: Vec<&str> = keys.iter().map(|k| k.0.as_str()).collect();
        assert_eq!(
            names,
            ["authors.lr", "batch", "model.form.sigma", "model.variant"]
        );
        assert_eq!(keys[0].1, vec![None, Some(json!(0.001))]);
        assert_eq!(keys[1].1, vec![Some(json!(16)), Some(json!(32))]);
        assert_eq!(keys[3].1, vec![Some(json!("rhp")), Some(json!("a"))]);
        // A run against itself differs nowhere; three runs differ where any one does.
        assert!(differing_keys(&[a.clone(), a.clone()]).is_empty());
        let mut c = a.clone();
        c["model"]["d_model"] = json!(32);
        let three = differing_keys(&[a.clone(), a, c]);
        assert_eq!(three.len(), 1);
        assert_eq!(three[0].0, "model.d_model");
        assert_eq!(three[0].1[2], Some(json!(32)));
    }

    #[test]
    fn cells_are_shortened_and_absent_keys_said() {
        assert_eq!(cell(None, 10), "(absent)");
        assert_eq!(cell(Some(&json!("rhp")), 10), "rhp");
        assert_eq!(cell(Some(&json!([1, 2])), 10), "[1,2]");
        assert_eq!(cell(Some(&json!("abcdefghijkl")), 5), "abcde…");
    }

    #[test]
    fn names_are_one_file_name() {
        assert!(check_name("demo").is_ok());
        for bad in ["", ".hidden", "a/b", "..", "a\\b"] {
            assert!(check_name(bad).is_err(), "{bad}");
        }
    }

    /// The curves average the training loss over windows of steps and keep every epoch's
    /// validation figures, epochs 1-based.
    #[test]
    fn curves_of_a_log() {
        let row = |kind: &'static str, step: u64, epoch: usize, loss: f64| LogRow {
            kind,
            step,
            epoch,
            terms: [loss, 0.0, 0.0, 0.0, 0.0],
            lr: 1e-3,
            samples_per_s: None,
            min_ade_m: (kind == "val").then_some(loss / 10.0),
            min_fde_m: (kind == "val").then_some(loss / 5.0),
            profiler: None,
        };
        let mut log: Vec<LogRow> = (1..=250).map(|s| row("train", s, 0, s as f64)).collect();
        log.push(row("val", 250, 0, 7.0));
        let c = curves_of("r", &log);
        // 250 steps in windows of 3: 84 points; the first is the mean of steps 1..3, the last
        // step 250 alone.
        assert_eq!(c.train_loss.len(), 84);
        assert_eq!(c.train_loss[0], (3.0, 2.0));
        assert_eq!(c.train_loss[82], (249.0, 248.0));
        assert_eq!(c.train_loss[83], (250.0, 250.0));
        assert_eq!(c.val_loss, vec![(250.0, 7.0)]);
        assert_eq!(c.val_min_ade_m, vec![(1.0, 0.7)]);
        assert_eq!(c.val_min_fde_m, vec![(1.0, 1.4)]);
    }
}
