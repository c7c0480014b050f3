//! The evaluation plots (plotters), each as SVG and PNG: multi-modal predictions of one window
//! (the paper's qualitative figures), box plots of the horizon-importance weights per scenario
//! group (Fig. 4), risk and horizon weights along one ego's consecutive windows (Fig. 5), and
//! the training curves of runs (for the report).
//!
//! Plots a reader can trust: a window is drawn to one scale on both axes (metres are metres),
//! with a second panel that stretches the lateral detail and says by how much; its title names
//! the run and the metrics' convention; risk is on a log axis (subjective risk is often a
//! hundred orders of magnitude below objective risk); and each colour stands for one meaning
//! in a figure ([`colours`]).
//!
//! Text needs a TrueType font: `RHP_FONT` names one, otherwise the usual DejaVu / Liberation
//! paths are tried (Debian: `apt-get install fonts-dejavu-core`, which `pipelines/setup.sh` does).
use crate::error::{Error, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// Font files tried when `RHP_FONT` is not set.
const FONT_PATHS: [&str; 4] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
];

/// Registers a TrueType font as plotters' `sans-serif` once per process.
fn ensure_font() -> Result<()> {
    static FONT: OnceLock<std::result::Result<(), String>> = OnceLock::new();
    FONT.get_or_init(|| {
        let candidates: Vec<PathBuf> = match std::env::var_os("RHP_FONT") {
            Some(p) => vec![PathBuf::from(p)],
            None => FONT_PATHS.iter().map(PathBuf::from).collect(),
        };
        for path in &candidates {
            if let Ok(bytes) = std::fs::read(path) {
                // plotters keeps fonts for the life of the process.
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                return plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
                    .map_err(|_| format!("{}: not a TrueType font", path.display()));
            }
        }
        Err(format!(
            "no TrueType font for the plots (tried {}); set RHP_FONT to a .ttf file or install fonts-dejavu-core",
            candidates
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ))
    })
    .clone()
    .map_err(Error::Input)
}

/// The colours of the figures, each named by what it means. Within a figure no colour stands
/// for two things (tested); the scenario groups of Fig. 4 keep their colour across figures.
pub mod colours {
    use plotters::style::RGBColor;

    /// The ego's history.
    pub const EGO_HISTORY: RGBColor = RGBColor(0, 0, 0);
    /// The neighbours' histories.
    pub const NEIGHBOURS: RGBColor = RGBColor(86, 180, 233);
    /// The true future.
    pub const TRUTH: RGBColor = RGBColor(0, 158, 115);
    /// The most probable predicted mode.
    pub const MOST_PROBABLE: RGBColor = RGBColor(213, 94, 0);
    /// The other predicted modes.
    pub const OTHER_MODES: RGBColor = RGBColor(240, 180, 150);
    /// Subjective risk (what the ego perceives) in the risk profile.
    pub const SUBJECTIVE_RISK: RGBColor = RGBColor(0, 0, 0);
    /// Objective risk in the risk profile.
    pub const OBJECTIVE_RISK: RGBColor = RGBColor(150, 150, 150);
    /// The horizon weights of 1..5 s: one sequential scale (viridis), dark to light.
    pub const HORIZONS: [RGBColor; 5] = [
        RGBColor(68, 1, 84),
        RGBColor(59, 82, 139),
        RGBColor(33, 145, 140),
        RGBColor(94, 201, 98),
        RGBColor(190, 170, 20),
    ];
    /// Runs in the training curves, in order (Okabe-Ito, then greys).
    pub const RUNS: [RGBColor; 8] = [
        RGBColor(0, 114, 178),
        RGBColor(213, 94, 0),
        RGBColor(0, 158, 115),
        RGBColor(204, 121, 167),
        RGBColor(230, 159, 0),
        RGBColor(86, 180, 233),
        RGBColor(0, 0, 0),
        RGBColor(120, 120, 120),
    ];

    /// The colour of a scenario group in Fig. 4 (Okabe-Ito: distinct for colour-blind
    /// readers too); an unknown group takes grey.
    pub fn group(name: &str) -> RGBColor {
        match name {
            "collision_in_5s" => RGBColor(213, 94, 0),
            "collision_in_10s" => RGBColor(230, 159, 0),
            "non_collision" => RGBColor(0, 114, 178),
            "crash" => RGBColor(204, 121, 167),
            "near_crash" => RGBColor(0, 158, 115),
            "safe" => RGBColor(0, 0, 0),
            _ => RGBColor(128, 128, 128),
        }
    }
}

/// One window to draw, in the agent-centric frame (m).
#[derive(Debug, Clone)]
pub struct WindowPlot {
    /// The run whose prediction it is (in the title).
    pub run: String,
    /// The window key (`dataset/recording/ego_id/t0_frame`), in the title.
    pub key: String,
    /// Ego positions over the 16 history steps.
    pub ego_history: Vec<[f64; 2]>,
    /// Each filled neighbour slot's positions at the history steps where it is present.
    pub neighbour_histories: Vec<Vec<[f64; 2]>>,
    /// The true ego future (25 steps).
    pub truth: Vec<[f64; 2]>,
    /// Predicted modes (25 steps each), with their probabilities.
    pub modes: Vec<(Vec<[f64; 2]>, f64)>,
    /// minADE and minFDE at 5 s (m) in the paper's convention (the one mode with the least
    /// summed displacement), for the title.
    pub paper_5s: (f64, f64),
    /// minADE and minFDE at 5 s (m), each a minimum over the modes (the per-horizon
    /// convention), for the title.
    pub per_horizon_5s: (f64, f64),
}

impl WindowPlot {
    /// The two title lines: the run and the window; its metrics, each convention named.
    pub fn titles(&self) -> (String, String) {
        (
            format!("{}: window {}", self.run, self.key),
            format!(
                "minADE / minFDE at 5 s: {:.2} / {:.2} m in the paper's convention (the mode with the least summed error), {:.2} / {:.2} m per-horizon minimum",
                self.paper_5s.0, self.paper_5s.1, self.per_horizon_5s.0, self.per_horizon_5s.1
            ),
        )
    }
}

/// The training curves of one run, from its `train_log.parquet`.
#[derive(Debug, Clone, Default)]
pub struct RunCurves {
    /// The run's name (the legend).
    pub run: String,
    /// Training loss by step: (step, loss averaged over the steps around it).
    pub train_loss: Vec<(f64, f64)>,
    /// Validation loss after each epoch: (step, loss).
    pub val_loss: Vec<(f64, f64)>,
    /// Validation minADE over 5 s after each epoch: (epoch, 1-based; m).
    pub val_min_ade_m: Vec<(f64, f64)>,
    /// Validation minFDE at 5 s after each epoch: (epoch, 1-based; m).
    pub val_min_fde_m: Vec<(f64, f64)>,
}

/// A figure to save.
#[derive(Debug, Clone, Copy)]
pub enum Figure<'a> {
    /// One window's multi-modal prediction ([`draw_window`]).
    Window(&'a WindowPlot),
    /// Horizon-weight box plots per group, with a title ([`draw_weight_boxes`]).
    WeightBoxes(&'a str, &'a [WeightGroup]),
    /// Risk and weights along one ego's windows, with a title ([`draw_profile`]).
    Profile(&'a str, &'a [ProfilePoint]),
    /// The training curves of runs ([`draw_curves`]).
    Curves(&'a [RunCurves]),
}

impl Figure<'_> {
    fn draw<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
    ) -> std::result::Result<(), String> {
        match self {
            Figure::Window(w) => draw_window(root, w).map(|_| ()),
            Figure::WeightBoxes(title, groups) => draw_weight_boxes(root, title, groups),
            Figure::Profile(title, points) => draw_profile(root, title, points),
            Figure::Curves(runs) => draw_curves(root, runs),
        }
    }

    /// The figure's size in pixels.
    pub fn size(&self) -> (u32, u32) {
        match self {
            Figure::Window(_) => (1000, 820),
            Figure::WeightBoxes(..) => (900, 560),
            Figure::Profile(..) => (900, 900),
            Figure::Curves(..) => (1000, 420),
        }
    }
}

/// `figure` as an SVG document (for pages that embed it, such as the report).
pub fn svg(figure: Figure<'_>) -> Result<String> {
    ensure_font()?;
    let mut out = String::new();
    {
        let root = SVGBackend::with_string(&mut out, figure.size()).into_drawing_area();
        figure
            .draw(&root)
            .map_err(|e| Error::Internal(format!("plot: {e}")))?;
        root.present()
            .map_err(|e| Error::Internal(format!("plot: {e}")))?;
    }
    Ok(out)
}

/// Writes `figure` as `stem.svg` and `stem.png` (each through a temporary file and a rename,
/// so a killed run leaves no half-drawn plot) and returns both paths.
pub fn save(stem: &Path, figure: Figure<'_>) -> Result<Vec<PathBuf>> {
    ensure_font()?;
    if let Some(dir) = stem.parent() {
        std::fs::create_dir_all(dir).map_err(|source| Error::io(dir.to_path_buf(), source))?;
    }
    let name = |ext: &str| {
        let mut s = stem.as_os_str().to_owned();
        s.push(ext);
        PathBuf::from(s)
    };
    let (svg, png) = (name(".svg"), name(".png"));
    let (tmp_svg, tmp_png) = (name(".tmp.svg"), name(".tmp.png"));
    let plot_err =
        |path: &Path, e: String| Error::Internal(format!("{}: plot: {e}", path.display()));
    let size = figure.size();
    {
        let root = SVGBackend::new(&tmp_svg, size).into_drawing_area();
        figure.draw(&root).map_err(|e| plot_err(&svg, e))?;
        root.present().map_err(|e| plot_err(&svg, e.to_string()))?;
    }
    {
        let root = BitMapBackend::new(&tmp_png, size).into_drawing_area();
        figure.draw(&root).map_err(|e| plot_err(&png, e))?;
        root.present().map_err(|e| plot_err(&png, e.to_string()))?;
    }
    for (tmp, dst) in [(&tmp_svg, &svg), (&tmp_png, &png)] {
        std::fs::rename(tmp, dst).map_err(|source| Error::io(dst.clone(), source))?;
    }
    Ok(vec![svg, png])
}

/// Axis bounds holding every point, padded by `pad` (m) and at least `min_span` wide.
fn bounds<'a>(points: impl Iterator<Item = &'a [f64; 2]>, pad: f64) -> ([f64; 2], [f64; 2]) {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in points {
        for k in 0..2 {
            if p[k].is_finite() {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
    }
    for k in 0..2 {
        if !lo[k].is_finite() {
            lo[k] = -1.0;
            hi[k] = 1.0;
        }
        lo[k] -= pad;
        hi[k] += pad;
    }
    (lo, hi)
}

/// Ranges that hold `lo..hi` (each axis) and draw one metre as many pixels on both axes of a
/// plotting area of `px` (width, height) pixels: the narrower range is widened about its
/// centre.
///
/// ```
/// use rhp_train::eval::plots::equal_aspect;
/// let (x, y) = equal_aspect([0.0, -2.0], [100.0, 2.0], (500, 100));
/// assert_eq!((x, y), ((0.0, 100.0), (-10.0, 10.0)));
/// ```
pub fn equal_aspect(lo: [f64; 2], hi: [f64; 2], px: (u32, u32)) -> ((f64, f64), (f64, f64)) {
    let (w, h) = (px.0.max(1) as f64, px.1.max(1) as f64);
    let metres_per_px = ((hi[0] - lo[0]) / w).max((hi[1] - lo[1]) / h).max(1e-9);
    let around = |c: f64, px: f64| (c - metres_per_px * px / 2.0, c + metres_per_px * px / 2.0);
    (
        around((lo[0] + hi[0]) / 2.0, w),
        around((lo[1] + hi[1]) / 2.0, h),
    )
}

/// The axes a window figure was drawn with: each panel's x and y ranges (m) and its plotting
/// area in pixels, as plotters measured it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindowAxes {
    /// The equal-aspect panel: x range, y range, (width, height) in pixels.
    pub equal: ((f64, f64), (f64, f64), (u32, u32)),
    /// The lateral-detail panel: x range, y range, (width, height) in pixels.
    pub detail: ((f64, f64), (f64, f64), (u32, u32)),
}

impl WindowAxes {
    /// How many times the lateral-detail panel stretches y against x.
    pub fn stretch(&self) -> f64 {
        let per_m = |(x, y, px): ((f64, f64), (f64, f64), (u32, u32))| {
            (px.0 as f64 / (x.1 - x.0), px.1 as f64 / (y.1 - y.0))
        };
        let (x, y) = per_m(self.detail);
        y / x
    }
}

/// Space around a window panel's plotting area (pixels): margin, x labels, y labels.
const WINDOW_MARGIN: u32 = 10;
const WINDOW_X_LABELS: u32 = 34;
const WINDOW_Y_LABELS: u32 = 52;

type Xy<'a, DB> = ChartContext<
    'a,
    DB,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// Draws the window's paths into `chart`: neighbours, ego history, truth, the other modes and
/// the most probable mode (with legend entries when `legend`).
fn window_series<DB: DrawingBackend>(
    chart: &mut Xy<'_, DB>,
    w: &WindowPlot,
    legend: bool,
) -> std::result::Result<(), String> {
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    let top1 = w
        .modes
        .iter()
        .enumerate()
        .fold(0, |b, (c, m)| if m.1 > w.modes[b].1 { c } else { b });
    let line = |c: RGBColor| {
        move |(x, y): (i32, i32)| PathElement::new(vec![(x, y), (x + 16, y)], c.stroke_width(3))
    };
    for (k, nb) in w.neighbour_histories.iter().enumerate() {
        let s = chart
            .draw_series(LineSeries::new(
                nb.iter().map(|q| (q[0], q[1])),
                colours::NEIGHBOURS.stroke_width(2),
            ))
            .map_err(e)?;
        if k == 0 && legend {
            s.label("neighbours (history, dot at t0)")
                .legend(line(colours::NEIGHBOURS));
        }
        if let Some(q) = nb.last() {
            chart
                .draw_series(std::iter::once(Circle::new(
                    (q[0], q[1]),
                    3,
                    colours::NEIGHBOURS.filled(),
                )))
                .map_err(e)?;
        }
    }
    let mut labelled = false;
    for (c, (m, _)) in w.modes.iter().enumerate() {
        if c == top1 {
            continue;
        }
        let s = chart
            .draw_series(LineSeries::new(
                m.iter().map(|q| (q[0], q[1])),
                colours::OTHER_MODES.stroke_width(2),
            ))
            .map_err(e)?;
        if !labelled && legend {
            let others: Vec<String> = (0..w.modes.len())
                .filter(|k| *k != top1)
                .map(|k| format!("{:.2}", w.modes[k].1))
                .collect();
            s.label(format!("other modes (p = {})", others.join(", ")))
                .legend(line(colours::OTHER_MODES));
        }
        labelled = true;
    }
    let s = chart
        .draw_series(LineSeries::new(
            w.ego_history.iter().map(|q| (q[0], q[1])),
            colours::EGO_HISTORY.stroke_width(3),
        ))
        .map_err(e)?;
    if legend {
        s.label("ego history").legend(line(colours::EGO_HISTORY));
    }
    let s = chart
        .draw_series(LineSeries::new(
            w.truth.iter().map(|q| (q[0], q[1])),
            colours::TRUTH.stroke_width(3),
        ))
        .map_err(e)?;
    if legend {
        s.label("ground truth").legend(line(colours::TRUTH));
    }
    if let Some((m, p)) = w.modes.get(top1) {
        let s = chart
            .draw_series(LineSeries::new(
                m.iter().map(|q| (q[0], q[1])),
                colours::MOST_PROBABLE.stroke_width(3),
            ))
            .map_err(e)?;
        if legend {
            s.label(format!("most probable mode (p = {p:.2})"))
                .legend(line(colours::MOST_PROBABLE));
        }
    }
    Ok(())
}

/// Draws one window's multi-modal prediction in two panels: on top to one scale on both axes
/// (the road as it is), below with the lateral axis stretched (the lateral detail, its
/// stretch in the axis label). History black, neighbours sky blue, truth green, the most
/// probable mode vermilion, the others light ([`colours`]). Returns the axes drawn.
pub fn draw_window<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    w: &WindowPlot,
) -> std::result::Result<WindowAxes, String> {
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    root.fill(&WHITE).map_err(e)?;
    let (title, subtitle) = w.titles();
    let root = root.titled(&title, ("sans-serif", 18)).map_err(e)?;
    let root = root.titled(&subtitle, ("sans-serif", 13)).map_err(e)?;
    let all = w
        .ego_history
        .iter()
        .chain(w.truth.iter())
        .chain(w.neighbour_histories.iter().flatten())
        .chain(w.modes.iter().flat_map(|m| m.0.iter()));
    let (lo, hi) = bounds(all, 3.0);
    let (width, height) = root.dim_in_pixel();
    let (top, bottom) = root.split_vertically(height * 2 / 5);
    let plot_px = |area_h: u32| {
        (
            width.saturating_sub(2 * WINDOW_MARGIN + WINDOW_Y_LABELS),
            area_h.saturating_sub(2 * WINDOW_MARGIN + WINDOW_X_LABELS),
        )
    };
    let (xr, yr) = equal_aspect(lo, hi, plot_px(top.dim_in_pixel().1));
    let mut equal = ChartBuilder::on(&top)
        .margin(WINDOW_MARGIN)
        .x_label_area_size(WINDOW_X_LABELS)
        .y_label_area_size(WINDOW_Y_LABELS)
        .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)
        .map_err(e)?;
    equal
        .configure_mesh()
        .x_desc("x (m, agent frame)")
        .y_desc("y (m), same scale")
        .draw()
        .map_err(e)?;
    window_series(&mut equal, w, false)?;
    // The lateral detail: the same x range, y over the paths (at least ±2 m).
    let (ylo, yhi) = (lo[1].min(-2.0), hi[1].max(2.0));
    let detail_px = plot_px(bottom.dim_in_pixel().1);
    let stretch = (detail_px.1 as f64 / (yhi - ylo)) / (detail_px.0 as f64 / (xr.1 - xr.0));
    let mut detail = ChartBuilder::on(&bottom)
        .margin(WINDOW_MARGIN)
        .x_label_area_size(WINDOW_X_LABELS)
        .y_label_area_size(WINDOW_Y_LABELS)
        .build_cartesian_2d(xr.0..xr.1, ylo..yhi)
        .map_err(e)?;
    detail
        .configure_mesh()
        .x_desc("x (m, agent frame)")
        .y_desc(format!("y (m), stretched {stretch:.1}x"))
        .draw()
        .map_err(e)?;
    window_series(&mut detail, w, true)?;
    detail
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(e)?;
    Ok(WindowAxes {
        equal: (xr, yr, equal.plotting_area().dim_in_pixel()),
        detail: (xr, (ylo, yhi), detail.plotting_area().dim_in_pixel()),
    })
}

/// Horizon-importance weights of the windows of one group.
#[derive(Debug, Clone)]
pub struct WeightGroup {
    /// Group name (`collision_in_5s`, `non_collision`, `crash`, ...).
    pub name: String,
    /// The 5 weights of each window.
    pub weights: Vec<[f64; 5]>,
}

/// Box plots of the horizon-importance weights per horizon, one box per group (Fig. 4), each
/// group in its own colour ([`colours::group`]).
pub fn draw_weight_boxes<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    groups: &[WeightGroup],
) -> std::result::Result<(), String> {
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    root.fill(&WHITE).map_err(e)?;
    let groups: Vec<&WeightGroup> = groups.iter().filter(|g| !g.weights.is_empty()).collect();
    let ymax = groups
        .iter()
        .flat_map(|g| g.weights.iter().flatten())
        .fold(0.0f64, |m, v| m.max(*v))
        .max(0.25)
        * 1.1;
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(48)
        .build_cartesian_2d((1i32..5i32).into_segmented(), 0f32..ymax as f32)
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc("horizon (s)")
        .y_desc("horizon-importance weight")
        .draw()
        .map_err(e)?;
    let n = groups.len().max(1) as f64;
    for (gi, g) in groups.iter().enumerate() {
        let color = colours::group(&g.name);
        // Boxes of a horizon sit side by side, centred on the horizon.
        let offset = (gi as f64 - (n - 1.0) / 2.0) * 14.0;
        let boxes: Vec<_> = (0..5)
            .map(|h| {
                let values: Vec<f64> = g.weights.iter().map(|w| w[h]).collect();
                Boxplot::new_vertical(
                    SegmentValue::CenterOf(h as i32 + 1),
                    &Quartiles::new(&values),
                )
                .width(12)
                .offset(offset)
                .style(color.stroke_width(2))
            })
            .collect();
        chart
            .draw_series(boxes)
            .map_err(e)?
            .label(format!("{} ({} windows)", g.name, g.weights.len()))
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 12, y + 5)], color.filled()));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(e)?;
    Ok(())
}

/// One window of an ego's sequence: its t0, the risk the ego perceives at t0, and the weights.
#[derive(Debug, Clone, Copy)]
pub struct ProfilePoint {
    /// t0 (s).
    pub t0_s: f64,
    /// Subjective risk total at t0.
    pub subjective_risk: f64,
    /// Objective risk total at t0.
    pub objective_risk: f64,
    /// Horizon-importance weights (1..5 s).
    pub weights: [f64; 5],
}

/// The log-axis range of positive risk values: whole decades around them (a value within a
/// billionth of a decade of a decade's mark counts as on it); `None` when none is positive.
///
/// ```
/// use rhp_train::eval::plots::risk_range;
/// let (lo, hi) = risk_range([1e-100, 0.0, 0.3]).unwrap();
/// assert!((lo.log10() + 100.0).abs() < 1e-9 && hi.log10().abs() < 1e-9);
/// assert_eq!(risk_range([0.0]), None);
/// ```
pub fn risk_range(values: impl IntoIterator<Item = f64>) -> Option<(f64, f64)> {
    let (lo, hi) = values
        .into_iter()
        .filter(|v| *v > 0.0 && v.is_finite())
        .fold((f64::INFINITY, 0.0f64), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if hi <= 0.0 {
        return None;
    }
    let lo = (lo.log10() + 1e-9).floor();
    let hi = (hi.log10() - 1e-9).ceil().max(lo + 1.0);
    Some((10f64.powf(lo), 10f64.powf(hi)))
}

/// One risk series of the profile on its own log axis (whole decades around its positive
/// values; a zero has no place on a log axis: the line breaks there, and the legend says how
/// many windows were left out).
fn risk_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    name: &str,
    colour: RGBColor,
    values: &[(f64, f64)],
    t: (f64, f64),
) -> std::result::Result<(), String> {
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    let positive = |v: f64| v > 0.0 && v.is_finite();
    let (lo, hi) = risk_range(values.iter().map(|p| p.1)).unwrap_or((1e-3, 1.0));
    // The axis is drawn in decades (log10 of the risk) and labelled as powers of ten:
    // plotters' own log axis finds no labels at a hundred orders of magnitude below 1.
    let (lo, hi) = (lo.log10().round(), hi.log10().round());
    let decades = (hi - lo).max(1.0);
    let step = (decades / 8.0).ceil().max(1.0);
    let mut chart = ChartBuilder::on(area)
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(64)
        .build_cartesian_2d(t.0..t.1, lo..lo + decades)
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc("t0 (s)")
        .y_desc(format!("{name} risk (log scale)"))
        .y_labels((decades / step) as usize + 1)
        // Every whole decade among the ticks plotters places (it rounds them to its own "nice"
        // steps, which need not fall on `lo + k * step`: filtering on those left a panel
        // spanning 1e-137..1e-3 without a single label).
        .y_label_formatter(&|v: &f64| {
            if (v - v.round()).abs() < 1e-6 {
                format!("1e{:.0}", v.round())
            } else {
                String::new()
            }
        })
        .draw()
        .map_err(e)?;
    // Decades of the positive values; a zero (NaN here) breaks the line.
    let values: Vec<(f64, f64)> = values
        .iter()
        .map(|(t, v)| (*t, if positive(*v) { v.log10() } else { f64::NAN }))
        .collect();
    let positive = |v: f64| v.is_finite();
    let zeros = values.iter().filter(|(_, v)| !positive(*v)).count();
    let label = if zeros > 0 {
        format!("{name} risk at t0 ({zeros} windows at 0 left out)")
    } else {
        format!("{name} risk at t0")
    };
    let mut first = true;
    for run in values
        .split(|(_, v)| !positive(*v))
        .filter(|r| !r.is_empty())
    {
        let s = chart
            .draw_series(LineSeries::new(run.iter().copied(), colour.stroke_width(2)))
            .map_err(e)?;
        if first {
            s.label(label.clone()).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 16, y)], colour.stroke_width(3))
            });
            first = false;
        }
    }
    if !first {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(e)?;
    }
    Ok(())
}

/// Risk and horizon-importance weights along one ego's windows (Fig. 5), three panels on one
/// time axis: subjective risk (what the ego perceives, often a hundred orders of magnitude
/// below the objective risk) and objective risk, each on its own log axis, then the weights.
/// Risk in black (subjective) and grey (objective), the horizons on one sequential scale
/// ([`colours`]).
pub fn draw_profile<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    points: &[ProfilePoint],
) -> std::result::Result<(), String> {
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    root.fill(&WHITE).map_err(e)?;
    let root = root.titled(title, ("sans-serif", 18)).map_err(e)?;
    let panels = root.split_evenly((3, 1));
    let t_lo = points.first().map_or(0.0, |p| p.t0_s);
    let t_hi = points.last().map_or(1.0, |p| p.t0_s).max(t_lo + 1.0);
    let subjective: Vec<(f64, f64)> = points.iter().map(|p| (p.t0_s, p.subjective_risk)).collect();
    let objective: Vec<(f64, f64)> = points.iter().map(|p| (p.t0_s, p.objective_risk)).collect();
    risk_panel(
        &panels[0],
        "subjective",
        colours::SUBJECTIVE_RISK,
        &subjective,
        (t_lo, t_hi),
    )?;
    risk_panel(
        &panels[1],
        "objective",
        colours::OBJECTIVE_RISK,
        &objective,
        (t_lo, t_hi),
    )?;
    let mut weights = ChartBuilder::on(&panels[2])
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(64)
        .build_cartesian_2d(t_lo..t_hi, 0f64..1f64)
        .map_err(e)?;
    weights
        .configure_mesh()
        .x_desc("t0 (s)")
        .y_desc("horizon weight")
        .draw()
        .map_err(e)?;
    for (h, colour) in colours::HORIZONS.into_iter().enumerate() {
        weights
            .draw_series(LineSeries::new(
                points.iter().map(|p| (p.t0_s, p.weights[h])),
                colour.stroke_width(2),
            ))
            .map_err(e)?
            .label(format!("{} s", h + 1))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 16, y)], colour.stroke_width(3))
            });
    }
    weights
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(e)?;
    Ok(())
}

/// Training curves of runs, one colour per run: the training loss by step (a line) and the
/// validation loss after each epoch (dots) on the left; validation minADE (solid) and minFDE
/// (dashed) by epoch on the right.
pub fn draw_curves<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    runs: &[RunCurves],
) -> std::result::Result<(), String> {
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    root.fill(&WHITE).map_err(e)?;
    let root = root
        .titled("training curves (train_log.parquet)", ("sans-serif", 18))
        .map_err(e)?;
    let (left, right) = root.split_horizontally(root.dim_in_pixel().0 * 11 / 20);
    let span = |values: &mut dyn Iterator<Item = (f64, f64)>| {
        values.fold(
            (
                (f64::INFINITY, f64::NEG_INFINITY),
                (f64::INFINITY, f64::NEG_INFINITY),
            ),
            |((xl, xh), (yl, yh)), (x, y)| {
                if x.is_finite() && y.is_finite() {
                    ((xl.min(x), xh.max(x)), (yl.min(y), yh.max(y)))
                } else {
                    ((xl, xh), (yl, yh))
                }
            },
        )
    };
    let padded = |(lo, hi): (f64, f64)| {
        if !lo.is_finite() {
            (0.0, 1.0)
        } else {
            let pad = ((hi - lo) * 0.05).max(1e-6);
            (lo - pad, hi + pad)
        }
    };
    let (lx, ly) = span(
        &mut runs
            .iter()
            .flat_map(|r| r.train_loss.iter().chain(&r.val_loss).copied()),
    );
    let (lx, ly) = (padded(lx), padded(ly));
    let mut loss = ChartBuilder::on(&left)
        .margin(10)
        .x_label_area_size(32)
        .y_label_area_size(56)
        .build_cartesian_2d(lx.0.max(0.0)..lx.1, ly.0..ly.1)
        .map_err(e)?;
    loss.configure_mesh()
        .x_desc("step")
        .y_desc("loss (line: training, dots: validation)")
        .draw()
        .map_err(e)?;
    for (k, r) in runs.iter().enumerate() {
        let colour = colours::RUNS[k % colours::RUNS.len()];
        loss.draw_series(LineSeries::new(
            r.train_loss.iter().copied(),
            colour.stroke_width(2),
        ))
        .map_err(e)?
        .label(r.run.clone())
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], colour.stroke_width(3)));
        loss.draw_series(
            r.val_loss
                .iter()
                .map(|p| Circle::new(*p, 4, colour.filled())),
        )
        .map_err(e)?;
    }
    loss.configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(e)?;
    let (mx, my) = span(
        &mut runs
            .iter()
            .flat_map(|r| r.val_min_ade_m.iter().chain(&r.val_min_fde_m).copied()),
    );
    let mx = if mx.0.is_finite() {
        (mx.0 - 0.5, mx.1 + 0.5)
    } else {
        (0.5, 1.5)
    };
    let my = padded((my.0.min(0.0), my.1));
    let mut metres = ChartBuilder::on(&right)
        .margin(10)
        .x_label_area_size(32)
        .y_label_area_size(56)
        .build_cartesian_2d(mx.0..mx.1, my.0.max(0.0)..my.1)
        .map_err(e)?;
    metres
        .configure_mesh()
        .x_desc("epoch")
        .y_desc("validation m (solid: minADE, dashed: minFDE)")
        // Epochs are whole: no labels between them.
        .x_label_formatter(&|v: &f64| {
            if (v - v.round()).abs() < 1e-6 {
                format!("{v:.0}")
            } else {
                String::new()
            }
        })
        .draw()
        .map_err(e)?;
    for (k, r) in runs.iter().enumerate() {
        let colour = colours::RUNS[k % colours::RUNS.len()];
        metres
            .draw_series(LineSeries::new(
                r.val_min_ade_m.iter().copied(),
                colour.stroke_width(2),
            ))
            .map_err(e)?;
        metres
            .draw_series(
                r.val_min_ade_m
                    .iter()
                    .map(|p| Circle::new(*p, 3, colour.filled())),
            )
            .map_err(e)?;
        metres
            .draw_series(DashedLineSeries::new(
                r.val_min_fde_m.iter().copied(),
                6,
                4,
                colour.stroke_width(2),
            ))
            .map_err(e)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A window as on a highway: 250 m along the road, 3 m across.
    fn highway_window() -> WindowPlot {
        let path = |x0: f64, dx: f64, y: f64, n: usize| -> Vec<[f64; 2]> {
            (0..n)
                .map(|k| [x0 + dx * k as f64, y * k as f64 / n as f64])
                .collect()
        };
        WindowPlot {
            run: "r".into(),
            key: "highD/01/7/100".into(),
            ego_history: path(-90.0, 6.0, 0.0, 16),
            neighbour_histories: vec![path(-60.0, 6.5, 0.2, 16)],
            truth: path(6.0, 6.0, 3.0, 25),
            modes: vec![
                (path(6.0, 6.2, 2.5, 25), 0.7),
                (path(6.0, 5.5, -1.0, 25), 0.3),
            ],
            paper_5s: (0.5, 1.25),
            per_horizon_5s: (0.5, 1.0),
        }
    }

    /// The top panel draws a metre as many pixels across as along (as plotters measured its
    /// plotting area) and holds every point; the lower panel stretches y and its label says by
    /// how much.
    #[test]
    fn a_window_is_drawn_to_one_scale_with_a_stretched_lateral_panel() {
        ensure_font().unwrap();
        let w = highway_window();
        let mut svg = String::new();
        let axes = {
            let root =
                SVGBackend::with_string(&mut svg, Figure::Window(&w).size()).into_drawing_area();
            draw_window(&root, &w).unwrap()
        };
        let ((x0, x1), (y0, y1), (pw, ph)) = axes.equal;
        let (along, across) = ((x1 - x0) / pw as f64, (y1 - y0) / ph as f64);
        assert!(
            (along / across - 1.0).abs() < 0.01,
            "{along} m/px along, {across} m/px across"
        );
        let points = w
            .ego_history
            .iter()
            .chain(&w.truth)
            .chain(w.modes.iter().flat_map(|m| &m.0))
            .chain(w.neighbour_histories.iter().flatten());
        for p in points {
            assert!(
                p[0] >= x0 && p[0] <= x1 && p[1] >= y0 && p[1] <= y1,
                "{p:?}"
            );
        }
        let stretch = axes.stretch();
        assert!(stretch > 5.0, "the lateral detail is stretched: {stretch}");
        assert!(
            svg.contains(&format!("stretched {stretch:.1}x")),
            "the label names the stretch {stretch:.1}"
        );
        // The title names the run and both conventions.
        assert!(svg.contains("r: window highD/01/7/100"));
        assert!(svg.contains("paper&apos;s convention") || svg.contains("paper's convention"));
        assert!(svg.contains("per-horizon minimum"));
    }

    #[test]
    fn equal_aspect_keeps_the_bounds_and_one_scale() {
        let (x, y) = equal_aspect([-90.0, -3.0], [160.0, 5.0], (900, 250));
        assert!(x.0 <= -90.0 && x.1 >= 160.0 && y.0 <= -3.0 && y.1 >= 5.0);
        assert!((((x.1 - x.0) / 900.0) / ((y.1 - y.0) / 250.0) - 1.0).abs() < 1e-12);
        // A tall scene widens x instead.
        let (x, y) = equal_aspect([0.0, 0.0], [10.0, 100.0], (100, 100));
        assert_eq!((x, y), ((-45.0, 55.0), (0.0, 100.0)));
    }

    /// One colour per meaning within each figure; the horizons do not take the risk's colours
    /// (red once stood for both "objective" and "1 s").
    #[test]
    fn no_colour_stands_for_two_things_in_a_figure() {
        fn distinct(what: &str, colours: &[RGBColor]) {
            for (i, a) in colours.iter().enumerate() {
                for b in &colours[i + 1..] {
                    assert_ne!(a, b, "{what}: one colour twice");
                }
            }
        }
        use colours::*;
        distinct(
            "window",
            &[EGO_HISTORY, NEIGHBOURS, TRUTH, MOST_PROBABLE, OTHER_MODES],
        );
        let mut profile = vec![SUBJECTIVE_RISK, OBJECTIVE_RISK];
        profile.extend(HORIZONS);
        distinct("risk profile", &profile);
        // Every group but `all`, which Fig. 4 does not draw.
        let groups: Vec<RGBColor> = crate::eval::tables::GROUPS[1..]
            .iter()
            .map(|g| group(g))
            .collect();
        distinct("Fig. 4 groups", &groups);
        distinct("runs", &RUNS);
    }

    /// Fig. 5 of ten windows (t0 = 0..9 s, uniform weights) whose subjective and objective
    /// risks at window `k` are `risks(k)`, as SVG text; and the points.
    fn profile_svg(risks: impl Fn(usize) -> (f64, f64)) -> (String, Vec<ProfilePoint>) {
        ensure_font().unwrap();
        let points: Vec<ProfilePoint> = (0..10)
            .map(|k| ProfilePoint {
                t0_s: k as f64,
                subjective_risk: risks(k).0,
                objective_risk: risks(k).1,
                weights: [0.2; 5],
            })
            .collect();
        let mut svg = String::new();
        {
            let root = SVGBackend::with_string(&mut svg, (900, 900)).into_drawing_area();
            draw_profile(&root, "t", &points).unwrap();
        }
        (svg, points)
    }

    /// Subjective risk a hundred orders of magnitude below objective risk is drawn on the log
    /// axis, zeros left out and said so.
    #[test]
    fn the_risk_profile_draws_tiny_risks_on_a_log_axis() {
        let (svg, points) = profile_svg(|k| {
            let subjective = if k == 3 { 0.0 } else { 1e-100 * (k + 1) as f64 };
            (subjective, 0.2 + 0.05 * k as f64)
        });
        assert!(svg.contains("log scale"));
        assert!(svg.contains("subjective risk at t0 (1 windows at 0 left out)"));
        assert!(svg.lines().any(|l| l.trim() == "objective risk at t0"));
        // The subjective panel's axis is labelled in its own decades.
        let labels: Vec<&str> = svg.lines().map(str::trim).collect();
        assert!(
            labels.contains(&"1e-100") && labels.contains(&"1e-99"),
            "{labels:?}"
        );
        let (lo, hi) = risk_range(points.iter().map(|p| p.subjective_risk)).unwrap();
        assert!((lo.log10() + 100.0).abs() < 1e-9 && (hi.log10() + 99.0).abs() < 1e-9);
    }

    /// A risk series spanning 134 decades (as along an ego that closes in on a neighbour)
    /// still has labelled decades on its axis, each a whole power of ten inside the range.
    #[test]
    fn a_risk_axis_of_many_decades_is_labelled() {
        let (svg, _) = profile_svg(|k| (10f64.powf(-137.0 + 14.9 * k as f64), 0.5));
        let decades: Vec<i32> = svg
            .lines()
            .filter_map(|l| l.trim().strip_prefix("1e"))
            .filter_map(|d| d.parse().ok())
            .filter(|d| *d < -1)
            .collect();
        assert!(decades.len() >= 3, "{decades:?}");
        assert!(
            decades.iter().all(|d| (-137..=-3).contains(d)),
            "{decades:?}"
        );
    }
}
