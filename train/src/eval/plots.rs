//! The evaluation plots (plotters), each as SVG and PNG: multi-modal predictions of one window
//! (the paper's qualitative figures), box plots of the horizon-importance weights per scenario
//! group (Fig. 4), and risk and horizon weights along one ego's consecutive windows (Fig. 5).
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

/// One window to draw, in the agent-centric frame (m).
#[derive(Debug, Clone)]
pub struct WindowPlot {
    /// The window key (`dataset/recording/ego_id/t0_frame`), the title.
    pub key: String,
    /// Ego positions over the 16 history steps.
    pub ego_history: Vec<[f64; 2]>,
    /// Each filled neighbour slot's positions at the history steps where it is present.
    pub neighbour_histories: Vec<Vec<[f64; 2]>>,
    /// The true ego future (25 steps).
    pub truth: Vec<[f64; 2]>,
    /// Predicted modes (25 steps each), with their probabilities.
    pub modes: Vec<(Vec<[f64; 2]>, f64)>,
    /// minADE and minFDE at 5 s (m), for the caption.
    pub min_ade_fde_5s: (f64, f64),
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
}

impl Figure<'_> {
    fn draw<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
    ) -> std::result::Result<(), String> {
        match self {
            Figure::Window(w) => draw_window(root, w),
            Figure::WeightBoxes(title, groups) => draw_weight_boxes(root, title, groups),
            Figure::Profile(title, points) => draw_profile(root, title, points),
        }
    }

    fn size(&self) -> (u32, u32) {
        match self {
            Figure::Window(_) => (1000, 520),
            Figure::WeightBoxes(..) => (900, 560),
            Figure::Profile(..) => (900, 700),
        }
    }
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

/// Draws one window's multi-modal prediction: history (black), neighbours (blue), truth
/// (green), the most probable mode in red and the others in pink.
pub fn draw_window<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    w: &WindowPlot,
) -> std::result::Result<(), String> {
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    root.fill(&WHITE).map_err(e)?;
    let all = w
        .ego_history
        .iter()
        .chain(w.truth.iter())
        .chain(w.neighbour_histories.iter().flatten())
        .chain(w.modes.iter().flat_map(|m| m.0.iter()));
    let (lo, hi) = bounds(all, 3.0);
    // Lateral motion is small: keep y at least ±8 m so lanes are readable.
    let (ylo, yhi) = (lo[1].min(-8.0), hi[1].max(8.0));
    let top1 = w
        .modes
        .iter()
        .enumerate()
        .fold(0, |b, (c, m)| if m.1 > w.modes[b].1 { c } else { b });
    let mut chart = ChartBuilder::on(root)
        .caption(
            format!(
                "{}  (minADE@5s {:.2} m, minFDE@5s {:.2} m)",
                w.key, w.min_ade_fde_5s.0, w.min_ade_fde_5s.1
            ),
            ("sans-serif", 18),
        )
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(48)
        .build_cartesian_2d(lo[0]..hi[0], ylo..yhi)
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc("x (m, agent frame)")
        .y_desc("y (m)")
        .draw()
        .map_err(e)?;
    let pink = RGBColor(244, 160, 190);
    let mut labelled = false;
    for (c, (m, _)) in w.modes.iter().enumerate() {
        if c == top1 {
            continue;
        }
        let s = chart
            .draw_series(LineSeries::new(
                m.iter().map(|q| (q[0], q[1])),
                pink.stroke_width(2),
            ))
            .map_err(e)?;
        if !labelled {
            let others: Vec<String> = (0..w.modes.len())
                .filter(|k| *k != top1)
                .map(|k| format!("{:.2}", w.modes[k].1))
                .collect();
            s.label(format!("other modes (p = {})", others.join(", ")))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], pink));
            labelled = true;
        }
    }
    for (k, nb) in w.neighbour_histories.iter().enumerate() {
        let s = chart
            .draw_series(LineSeries::new(
                nb.iter().map(|q| (q[0], q[1])),
                BLUE.mix(0.6).stroke_width(2),
            ))
            .map_err(e)?;
        if k == 0 {
            s.label("neighbours (history)")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], BLUE));
        }
        if let Some(q) = nb.last() {
            chart
                .draw_series(std::iter::once(Circle::new((q[0], q[1]), 3, BLUE.filled())))
                .map_err(e)?;
        }
    }
    chart
        .draw_series(LineSeries::new(
            w.ego_history.iter().map(|q| (q[0], q[1])),
            BLACK.stroke_width(3),
        ))
        .map_err(e)?
        .label("ego history")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], BLACK));
    chart
        .draw_series(LineSeries::new(
            w.truth.iter().map(|q| (q[0], q[1])),
            GREEN.stroke_width(3),
        ))
        .map_err(e)?
        .label("ground truth")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], GREEN));
    if let Some((m, p)) = w.modes.get(top1) {
        chart
            .draw_series(LineSeries::new(
                m.iter().map(|q| (q[0], q[1])),
                RED.stroke_width(3),
            ))
            .map_err(e)?
            .label(format!("most probable mode p={p:.2}"))
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], RED));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(e)?;
    Ok(())
}

/// Horizon-importance weights of the windows of one group.
#[derive(Debug, Clone)]
pub struct WeightGroup {
    /// Group name (`collision_in_5s`, `non_collision`, `crash`, ...).
    pub name: String,
    /// The 5 weights of each window.
    pub weights: Vec<[f64; 5]>,
}

/// Box plots of the horizon-importance weights per horizon, one box per group (Fig. 4).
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
    let palette = [
        RED,
        BLUE,
        GREEN,
        MAGENTA,
        CYAN,
        BLACK,
        RGBColor(230, 140, 0),
    ];
    let n = groups.len().max(1) as f64;
    for (gi, g) in groups.iter().enumerate() {
        let color = palette[gi % palette.len()];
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
                .style(color)
            })
            .collect();
        chart
            .draw_series(boxes)
            .map_err(e)?
            .label(format!("{} ({} windows)", g.name, g.weights.len()))
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 12, y + 5)], color));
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

/// Risk (top) and horizon-importance weights (bottom) along one ego's windows (Fig. 5).
pub fn draw_profile<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    points: &[ProfilePoint],
) -> std::result::Result<(), String> {
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    root.fill(&WHITE).map_err(e)?;
    let root = root.titled(title, ("sans-serif", 18)).map_err(e)?;
    let (top, bottom) = root.split_vertically(root.dim_in_pixel().1 / 2);
    let t_lo = points.first().map_or(0.0, |p| p.t0_s);
    let t_hi = points.last().map_or(1.0, |p| p.t0_s).max(t_lo + 1.0);
    let rmax = points
        .iter()
        .map(|p| p.subjective_risk.max(p.objective_risk))
        .fold(0.0f64, f64::max)
        .max(1e-6)
        * 1.1;
    let mut risk = ChartBuilder::on(&top)
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(56)
        .build_cartesian_2d(t_lo..t_hi, 0f64..rmax)
        .map_err(e)?;
    // Risk values span orders of magnitude between scenes: scientific labels when small.
    let risk_label = move |v: &f64| {
        if rmax < 0.1 {
            format!("{v:.1e}")
        } else {
            format!("{v:.2}")
        }
    };
    risk.configure_mesh()
        .x_desc("t0 (s)")
        .y_desc("risk at t0")
        .y_label_formatter(&risk_label)
        .draw()
        .map_err(e)?;
    risk.draw_series(LineSeries::new(
        points.iter().map(|p| (p.t0_s, p.subjective_risk)),
        BLUE.stroke_width(2),
    ))
    .map_err(e)?
    .label("subjective")
    .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], BLUE));
    risk.draw_series(LineSeries::new(
        points.iter().map(|p| (p.t0_s, p.objective_risk)),
        RED.stroke_width(2),
    ))
    .map_err(e)?
    .label("objective")
    .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], RED));
    risk.configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(e)?;
    let mut weights = ChartBuilder::on(&bottom)
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(56)
        .build_cartesian_2d(t_lo..t_hi, 0f64..1f64)
        .map_err(e)?;
    weights
        .configure_mesh()
        .x_desc("t0 (s)")
        .y_desc("horizon weight")
        .draw()
        .map_err(e)?;
    let palette = [RED, RGBColor(230, 140, 0), GREEN, BLUE, MAGENTA];
    for (h, color) in palette.into_iter().enumerate() {
        weights
            .draw_series(LineSeries::new(
                points.iter().map(|p| (p.t0_s, p.weights[h])),
                color.stroke_width(2),
            ))
            .map_err(e)?
            .label(format!("{} s", h + 1))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color));
    }
    weights
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(e)?;
    Ok(())
}
