//! The authors' network inputs built from this project's `tracks`, for a window anchored at
//! (recording, ego, t0 frame) like ours: their loader's 13 features per agent and step, the
//! 31 (highD) or 19 (SHRP2) agent rows in their slot order, their history risk constants, in
//! feet and in their axis order (AUTHORS-CODE.md sections 1.1 to 1.3).
//!
//! highD is rebuilt exactly from our road frame: the ingest's conversion is invertible per
//! driving direction (raw `x = +-X`, `y = -+Y`, the bounding box's top-left corner = centre
//! minus half the size), frames are the raw 25 Hz numbers and our 5 Hz steps are their 5-frame
//! stride. What differs is documented in docs/authors-checkpoints.md: their tracks drop
//! vehicles with non-consecutive frames, recording 26's lane 5 rows are dropped, and float
//! rounding of the ingest. SHRP2's preprocessing is not published: our event frame stands in
//! for theirs, neighbours are the 18 nearest objects with a full history, and the loader's risk
//! formulas (with its rotation quirk) are applied to them.
use super::{AuthorsDataset, FEATURES, FT};
use crate::error::{Error, Result};
use rhp_schemas::features::{FUTURE_STEPS, HISTORY_STEPS, HORIZONS};
use rhp_schemas::geometry::AgentFrame;
use rhp_schemas::table::Table;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The raw-axis signs of a road: raw `x = sx * X`, raw `y = sy * Y` (and the same for
/// velocities and accelerations).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisSigns {
    /// Sign of the raw x along our road x.
    pub sx: f64,
    /// Sign of the raw y along our road y.
    pub sy: f64,
}

impl AxisSigns {
    /// highD direction 2 moves toward raw +x with raw y pointing down (our y to the left);
    /// direction 1 is the reverse. SHRP2: our event frame is taken as theirs.
    pub fn of(dataset: AuthorsDataset, road: i32) -> Self {
        match (dataset, road) {
            (AuthorsDataset::HighD, 1) => Self { sx: -1.0, sy: 1.0 },
            (AuthorsDataset::HighD, _) => Self { sx: 1.0, sy: -1.0 },
            (AuthorsDataset::Shrp2, _) => Self { sx: 1.0, sy: 1.0 },
        }
    }
}

/// One agent's state at one step in the authors' raw axes, metres and seconds.
#[derive(Debug, Clone, Copy, PartialEq)]
struct RawState {
    x: f64,
    y: f64,
    vx: f64,
    vy: f64,
    ax: f64,
    ay: f64,
    length: f64,
    width: f64,
    lane_or_psi: f64,
}

/// One recording's tracks, indexed by agent and frame (rows of a tracks table, which may hold
/// other recordings too: SHRP2's files are one per scenario, several events each).
#[derive(Debug)]
pub struct TrackIndex {
    table: Arc<Table>,
    /// Rows of each agent, sorted by frame.
    by_agent: HashMap<i64, Vec<usize>>,
    /// Rows of each frame.
    by_frame: HashMap<i64, Vec<usize>>,
}

impl TrackIndex {
    /// The index of the rows of `recording` in `table`.
    pub fn of_recording(table: Arc<Table>, recording: &str) -> Self {
        let wanted = table.recordings.iter().position(|r| r == recording);
        let mut by_agent: HashMap<i64, Vec<usize>> = HashMap::new();
        let mut by_frame: HashMap<i64, Vec<usize>> = HashMap::new();
        for r in 0..table.len() {
            if Some(table.rec[r] as usize) != wanted {
                continue;
            }
            by_agent.entry(table.agent_id[r]).or_default().push(r);
            by_frame.entry(table.frame[r]).or_default().push(r);
        }
        for rows in by_agent.values_mut() {
            rows.sort_by_key(|r| table.frame[*r]);
        }
        Self {
            table,
            by_agent,
            by_frame,
        }
    }

    fn at(&self, agent: i64, frame: i64) -> Option<usize> {
        let rows = self.by_agent.get(&agent)?;
        let t = &self.table;
        rows.binary_search_by_key(&frame, |r| t.frame[*r])
            .ok()
            .map(|i| rows[i])
    }

    fn raw(&self, dataset: AuthorsDataset, r: usize) -> RawState {
        let t = &self.table;
        let s = AxisSigns::of(dataset, t.road[r]);
        let (xc, yc) = (s.sx * t.x[r], s.sy * t.y[r]);
        let (length, width) = (t.length[r], t.width[r]);
        match dataset {
            // highD's reference point: the bounding box's top-left corner (raw y points down).
            AuthorsDataset::HighD => RawState {
                x: xc - length / 2.0,
                y: yc - width / 2.0,
                vx: s.sx * t.vx[r],
                vy: s.sy * t.vy[r],
                ax: s.sx * t.ax[r],
                ay: s.sy * t.ay[r],
                length,
                width,
                lane_or_psi: t.lane_id[r].unwrap_or(0) as f64,
            },
            AuthorsDataset::Shrp2 => RawState {
                x: xc,
                y: yc,
                vx: t.vx[r],
                vy: t.vy[r],
                ax: t.ax[r],
                ay: t.ay[r],
                length,
                width,
                lane_or_psi: t.heading[r],
            },
        }
    }
}

/// The store's tracks, read a file at a time and indexed a recording at a time: a
/// recording's file is `tracks/<dataset>/<recording>.parquet` where it exists (highD), else
/// the file of the dataset's tracks that holds it (SHRP2: one file per scenario).
#[derive(Debug)]
pub struct TrackSource {
    store: PathBuf,
    /// The file of each recording found so far.
    located: HashMap<(String, String), PathBuf>,
    /// The last file read.
    file: Option<(PathBuf, Arc<Table>)>,
    /// The last recording indexed.
    current: Option<((String, String), TrackIndex)>,
}

impl TrackSource {
    /// Tracks of `store`, nothing read yet.
    pub fn new(store: &Path) -> Self {
        Self {
            store: store.to_path_buf(),
            located: HashMap::new(),
            file: None,
            current: None,
        }
    }

    /// The index of `recording` of `dataset`.
    pub fn index(&mut self, dataset: &str, recording: &str) -> Result<&TrackIndex> {
        self.load(dataset, recording)?;
        match &self.current {
            Some((_, idx)) => Ok(idx),
            None => Err(Error::Internal("track index not kept".into())),
        }
    }

    fn load(&mut self, dataset: &str, recording: &str) -> Result<()> {
        let key = (dataset.to_string(), recording.to_string());
        if self.current.as_ref().is_some_and(|(k, _)| *k == key) {
            return Ok(());
        }
        let path = self.locate(dataset, recording)?;
        let table = match &self.file {
            Some((p, t)) if *p == path => t.clone(),
            _ => {
                let t = Arc::new(read_table(&path)?);
                self.file = Some((path, t.clone()));
                t
            }
        };
        self.current = Some((key, TrackIndex::of_recording(table, recording)));
        Ok(())
    }

    /// The tracks file that holds `recording`.
    fn locate(&mut self, dataset: &str, recording: &str) -> Result<PathBuf> {
        let key = (dataset.to_string(), recording.to_string());
        if let Some(p) = self.located.get(&key) {
            return Ok(p.clone());
        }
        let store = rhp_schemas::store::Store::new(&self.store);
        let own = store.tracks(dataset, recording);
        if own.exists() {
            self.located.insert(key, own.clone());
            return Ok(own);
        }
        let dir = own.parent().map(Path::to_path_buf).unwrap_or_default();
        let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
            .map_err(|source| Error::io(dir.clone(), source))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "parquet"))
            .collect();
        files.sort();
        for f in files {
            if self.located.values().any(|p| *p == f) {
                continue;
            }
            let table = read_table(&f)?;
            for r in &table.recordings {
                self.located
                    .insert((dataset.to_string(), r.clone()), f.clone());
            }
            if table.recordings.iter().any(|r| r == recording) {
                self.file = Some((f.clone(), Arc::new(table)));
                return Ok(f);
            }
        }
        Err(Error::Input(format!(
            "{}: no tracks of {dataset} recording `{recording}` (the authors' inputs are built from tracks)",
            dir.display()
        )))
    }
}

/// Reads one tracks file (schema checked).
fn read_table(path: &Path) -> Result<Table> {
    Table::read(path, &rhp_schemas::tracks::tracks()).map_err(|e| Error::Read {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// The inputs of one window in the collate layout of their loader.
#[derive(Debug, Clone, PartialEq)]
pub struct WindowInput {
    /// `[N, 16, 13]` row-major grid features (ft).
    pub grid: Vec<f32>,
    /// `[N]` 1 for filled rows.
    pub adj: Vec<f32>,
    /// highD's direction flag (1: the ego's raw x grows over its history; picks the template
    /// set); 0 on SHRP2.
    pub direction: i64,
    /// The raw-axis signs of the ego's road, to bring the outputs back to our frame.
    pub signs: AxisSigns,
}

/// Raw 25 Hz (highD) or 10 Hz (SHRP2) frames per 5 Hz step.
pub fn frame_step(dataset: AuthorsDataset) -> i64 {
    match dataset {
        AuthorsDataset::HighD => 5,
        AuthorsDataset::Shrp2 => 2,
    }
}

/// Signed bumper gap along one axis: `max(|d| - size/2, 0) * d / (|d| + 0.01)`.
fn gap(d: f64, half_sizes: f64) -> f64 {
    (d.abs() - half_sizes).max(0.0) * d / (d.abs() + 0.01)
}

/// Gaps and sign-normalised closing speeds of a neighbour, metres (their loaders' geometry).
fn geometry(e: &RawState, j: &RawState) -> (f64, f64, f64, f64) {
    let (dx, dy) = (e.x - j.x, e.y - j.y);
    let gx = gap(dx, 0.5 * (e.length + j.length));
    let gy = gap(dy, 0.5 * (e.width + j.width));
    let dvx = -(e.vx - j.vx) * gx / (gx.abs() + 0.01);
    let dvy = -(e.vy - j.vy) * gy / (gy.abs() + 0.01);
    (gx, gy, dvx, dvy)
}

/// The highD preprocessing's candidate test: subjective or objective field above 0.005.
fn highd_candidate(e: &RawState, j: &RawState) -> bool {
    let (gx, gy, dvx, dvy) = geometry(e, j);
    let s = e.vx.abs();
    let subj = (-(gx / (1.5 * s + 2.0)).abs().powf(0.04 * s + 2.0)
        - (gy / (0.03 * s + 1.0)).abs().powf(5.5))
    .exp();
    let v = dvx.hypot(dvy).max(1e-4);
    let dm2 = (dvx * gy - dvy * gx).powi(2) / (v * v);
    let td = -(dvx * gx + dvy * gy) / (v * v);
    let td = 1.0 / (1.0 / td).max(1e-4);
    let obj = (-(dm2 / 3.0).powi(5)).exp() * (-(td / 5.0).powi(4)).exp();
    subj > 0.005 || obj > 0.005
}

/// The loader's history risk of a neighbour at t0: (subjective, objective), up to e^2 each.
fn history_risk(dataset: AuthorsDataset, e: &RawState, j: &RawState) -> (f64, f64) {
    match dataset {
        AuthorsDataset::HighD => {
            let (gx, gy, dvx, dvy) = geometry(e, j);
            let s = e.vx.abs();
            let subj = (-2.0
                * ((gx / (1.5 * s + 2.0)).abs().powf(0.04 * s + 2.0)
                    + (gy / (0.03 * s + 1.0)).abs().powf(5.5)
                    - 1.0))
                .exp();
            (
                subj,
                loader_objective(gx, gy, dvx, dvy, 3.0, 5.0, 5, 3, 2.0),
            )
        }
        AuthorsDataset::Shrp2 => {
            let psi = e.lane_or_psi;
            let (c, s) = (psi.cos(), psi.sin());
            let (dx0, dy0) = (e.x - j.x, e.y - j.y);
            let dx = dx0 * c + dy0 * s;
            // Their rotation uses the already rotated dx for dy (kept).
            let dy = -dx * s + dy0 * c;
            let gx = gap(dx, 0.5 * (e.length + 2.0));
            let gy = gap(dy, 0.5 * (e.width + j.width));
            let sx = gx / (gx.abs() + 0.01);
            let sy = gy / (gy.abs() + 0.01);
            let dvx = -(c * (e.vx - j.vx) + s * (e.vy - j.vy)) * sx;
            let dvy = -(s * j.vx - c * j.vy) * sy;
            let subj = (-(gx / (1.5 * e.vx.abs() + 2.0))
                .abs()
                .powf(0.04 * e.vx.abs() + 2.0)
                - (gy / (e.vy.abs() + 1.0)).abs().powf(5.5)
                + 2.0)
                .exp();
            (
                subj,
                loader_objective(gx, gy, dvx, dvy, 5.0, 7.5, 5, 3, 1.0),
            )
        }
    }
}

/// `exp(-a (dm2/d)^bp + 1) exp(-a (td/t)^bt + 1)` with the loaders' time clamp and mask.
#[allow(clippy::too_many_arguments)]
fn loader_objective(
    gx: f64,
    gy: f64,
    dvx: f64,
    dvy: f64,
    d: f64,
    t: f64,
    bp: i32,
    bt: i32,
    a: f64,
) -> f64 {
    let speed = dvx.hypot(dvy);
    let moving = speed != 0.0 && gx * gx + gy * gy > 0.0;
    let v = speed.max(1e-4);
    let dm2 = (dvx * gy - dvy * gx).powi(2) / (v * v);
    let td1 = -(dvx * gx + dvy * gy) / (v * v);
    let td = 1.0 / (1.0 / (td1 + 1e-6)).max(1e-4);
    if !moving {
        return 0.0;
    }
    (-a * (dm2 / d).powi(bp) + 1.0).exp() * (-a * (td / t).powi(bt) + 1.0).exp()
}

/// -1, 0, 1 for a lane id smaller than, equal to or larger than the ego's ("left", "center",
/// "right" in their preprocessing).
fn lane_side(lane: f64, ego_lane: f64) -> i32 {
    match lane.total_cmp(&ego_lane) {
        std::cmp::Ordering::Less => -1,
        std::cmp::Ordering::Equal => 0,
        std::cmp::Ordering::Greater => 1,
    }
}

/// The neighbour ids in their row order (row = index + 1; 0 = empty), at frame `t0`.
fn neighbour_slots(
    dataset: AuthorsDataset,
    idx: &TrackIndex,
    ego: i64,
    e: &RawState,
    road: i32,
    t0: i64,
) -> Vec<i64> {
    let tab = &idx.table;
    let others: Vec<(i64, RawState)> = idx
        .by_frame
        .get(&t0)
        .into_iter()
        .flatten()
        .filter(|r| tab.agent_id[**r] != ego && tab.road[**r] == road)
        .map(|r| (tab.agent_id[*r], idx.raw(dataset, *r)))
        .collect();
    let dist = |j: &RawState| (e.x - j.x).hypot(e.y - j.y);
    let nearest = |mut v: Vec<(i64, RawState)>, k: usize| {
        v.sort_by(|a, b| dist(&a.1).total_cmp(&dist(&b.1)).then(a.0.cmp(&b.0)));
        v.truncate(k);
        v.into_iter().map(|(id, _)| id).collect::<Vec<_>>()
    };
    match dataset {
        AuthorsDataset::HighD => {
            let cands: Vec<(i64, RawState)> = others
                .into_iter()
                .filter(|(_, j)| highd_candidate(e, j))
                .collect();
            let mut slots = vec![0i64; 30];
            // leftUp, rightUp, centerUp, leftDown, rightDown, centerDown; 5 nearest each.
            for (slot, (up, lane)) in [
                (true, -1),
                (true, 1),
                (true, 0),
                (false, -1),
                (false, 1),
                (false, 0),
            ]
            .into_iter()
            .enumerate()
            {
                let members = cands
                    .iter()
                    .filter(|(_, j)| (j.x > e.x) == up)
                    .filter(|(_, j)| lane_side(j.lane_or_psi, e.lane_or_psi) == lane)
                    .copied()
                    .collect();
                for (rank, id) in nearest(members, 5).into_iter().enumerate() {
                    slots[5 * slot + rank] = id;
                }
            }
            slots
        }
        AuthorsDataset::Shrp2 => {
            let mut ids = nearest(others, 18);
            ids.resize(18, 0);
            ids
        }
    }
}

/// Builds the inputs of the window of `ego` at frame `t0`; `Ok(None)` when the ego lacks its
/// 16 history steps in the tracks.
pub fn window_input(
    dataset: AuthorsDataset,
    idx: &TrackIndex,
    ego: i64,
    t0: i64,
) -> Result<Option<WindowInput>> {
    Ok(input_and_slots(dataset, idx, ego, t0)?.map(|(input, _)| input))
}

/// [`window_input`] and the neighbour ids of its rows 1.. (0: an empty slot).
fn input_and_slots(
    dataset: AuthorsDataset,
    idx: &TrackIndex,
    ego: i64,
    t0: i64,
) -> Result<Option<(WindowInput, Vec<i64>)>> {
    let step = frame_step(dataset);
    let n = dataset.agents();
    let history = |agent: i64| -> Option<Vec<usize>> {
        (0..HISTORY_STEPS as i64)
            .map(|s| idx.at(agent, t0 - (HISTORY_STEPS as i64 - 1 - s) * step))
            .collect()
    };
    let Some(ego_rows) = history(ego) else {
        return Ok(None);
    };
    let r0 = ego_rows[HISTORY_STEPS - 1];
    let road = idx.table.road[r0];
    let e = idx.raw(dataset, r0);
    let slots = neighbour_slots(dataset, idx, ego, &e, road, t0);
    let mut grid = vec![0f32; n * HISTORY_STEPS * FEATURES];
    let mut adj = vec![0f32; n];
    let mut risk_sum = (0.0, 0.0);
    let mut fill = |row: usize, rows: &[usize], rel: (f64, f64), risk: (f64, f64)| {
        let own = idx.raw(dataset, rows[HISTORY_STEPS - 1]);
        for (s, r) in rows.iter().enumerate() {
            let st = idx.raw(dataset, *r);
            let f = [
                (st.y - own.y) / FT,
                (st.x - own.x) / FT,
                st.vy / FT,
                st.vx / FT,
                st.lane_or_psi,
                st.length / FT,
                st.width / FT,
                st.ay / FT,
                st.ax / FT,
                rel.0 / FT,
                rel.1 / FT,
                risk.0,
                risk.1,
            ];
            let at = (row * HISTORY_STEPS + s) * FEATURES;
            for (o, v) in grid[at..at + FEATURES].iter_mut().zip(f) {
                *o = v as f32;
            }
        }
    };
    for (i, id) in slots.iter().enumerate() {
        if *id == 0 {
            continue;
        }
        let Some(rows) = history(*id) else { continue };
        let j = idx.raw(dataset, rows[HISTORY_STEPS - 1]);
        let risk = history_risk(dataset, &e, &j);
        risk_sum = (risk_sum.0 + risk.0, risk_sum.1 + risk.1);
        fill(i + 1, &rows, (j.y - e.y, j.x - e.x), risk);
        adj[i + 1] = 1.0;
    }
    fill(0, &ego_rows, (0.0, 0.0), risk_sum);
    // The ego row's features 9, 10 are 0 (fill's rel) and 11, 12 the sums over neighbours.
    adj[0] = 1.0;
    let first = idx.raw(dataset, ego_rows[0]);
    let direction = match dataset {
        AuthorsDataset::HighD => i64::from(e.x - first.x > 0.0),
        AuthorsDataset::Shrp2 => 0,
    };
    Ok(Some((
        WindowInput {
            grid,
            adj,
            direction,
            signs: AxisSigns::of(dataset, road),
        },
        slots,
    )))
}

/// One window's inputs and training targets in their loader's layout (AUTHORS-CODE.md 1.2):
/// what their training step reads of a sample.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainingWindow {
    /// The network's inputs.
    pub input: WindowInput,
    /// `[25, 2]` the ego's future offsets from its t0 position (ft, (y, x) as `grid`).
    pub fut: Vec<f32>,
    /// `[25, 2]` the ego's future velocities (ft/s, (vy, vx)).
    pub v_fut: Vec<f32>,
    /// `[25]` 1 where the ego's future step is in the tracks.
    pub mask: Vec<f32>,
    /// `[N, 5, 4]` every filled row's state at 1..5 s relative to the ego's t0 position
    /// (m, (x, y, vx, vy)): the track where it has the frame, else constant velocity from t0;
    /// 0 on empty rows. The coarse endpoint predictor's targets.
    pub foe_future: Vec<f32>,
    /// The window's heading (rad, road frame): with `input.signs`, the map to the agent frame.
    pub heading: f64,
}

impl TrainingWindow {
    /// The 2 x 2 map (row-major) from their raw-axis offsets (x, y) to the agent frame of
    /// the window: `R(-heading) diag(sx, sy)` (as [`super::frame::to_agent_frame`]).
    pub fn to_agent(&self) -> [f32; 4] {
        let r = AgentFrame::heading(self.heading).to_agent();
        let (sx, sy) = (self.input.signs.sx, self.input.signs.sy);
        [
            (r[(0, 0)] * sx) as f32,
            (r[(0, 1)] * sy) as f32,
            (r[(1, 0)] * sx) as f32,
            (r[(1, 1)] * sy) as f32,
        ]
    }
}

/// Builds the inputs and training targets of the window of `ego` at frame `t0` (heading
/// `heading`, from the windows file); `Ok(None)` when the ego lacks its 16 history steps.
pub fn training_window(
    dataset: AuthorsDataset,
    idx: &TrackIndex,
    ego: i64,
    t0: i64,
    heading: f64,
) -> Result<Option<TrainingWindow>> {
    let Some((input, slots)) = input_and_slots(dataset, idx, ego, t0)? else {
        return Ok(None);
    };
    let step = frame_step(dataset);
    let per_second = step * (FUTURE_STEPS / HORIZONS) as i64;
    let Some(r0) = idx.at(ego, t0) else {
        return Ok(None);
    };
    let e = idx.raw(dataset, r0);
    let mut fut = vec![0f32; FUTURE_STEPS * 2];
    let mut v_fut = vec![0f32; FUTURE_STEPS * 2];
    let mut mask = vec![0f32; FUTURE_STEPS];
    for k in 0..FUTURE_STEPS {
        if let Some(r) = idx.at(ego, t0 + (k as i64 + 1) * step) {
            let st = idx.raw(dataset, r);
            fut[2 * k] = ((st.y - e.y) / FT) as f32;
            fut[2 * k + 1] = ((st.x - e.x) / FT) as f32;
            v_fut[2 * k] = (st.vy / FT) as f32;
            v_fut[2 * k + 1] = (st.vx / FT) as f32;
            mask[k] = 1.0;
        }
    }
    // Row ids in the input's order: the ego, then the filled neighbour slots.
    let n = dataset.agents();
    let mut foe_future = vec![0f32; n * HORIZONS * 4];
    for row in 0..n {
        if input.adj[row] == 0.0 {
            continue;
        }
        let id = if row == 0 { ego } else { slots[row - 1] };
        let Some(rj) = idx.at(id, t0) else { continue };
        let j0 = idx.raw(dataset, rj);
        for h in 0..HORIZONS {
            let secs = (h + 1) as f64;
            let st = idx
                .at(id, t0 + (h as i64 + 1) * per_second)
                .map(|r| idx.raw(dataset, r))
                .map_or(
                    (j0.x + j0.vx * secs, j0.y + j0.vy * secs, j0.vx, j0.vy),
                    |s| (s.x, s.y, s.vx, s.vy),
                );
            let at = (row * HORIZONS + h) * 4;
            foe_future[at] = (st.0 - e.x) as f32;
            foe_future[at + 1] = (st.1 - e.y) as f32;
            foe_future[at + 2] = st.2 as f32;
            foe_future[at + 3] = st.3 as f32;
        }
    }
    Ok(Some(TrainingWindow {
        input,
        fut,
        v_fut,
        mask,
        foe_future,
        heading,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The loader's history risk: at zero gap and zero closing speed the subjective field
    /// is at its maximum e^2 and the objective one 0 (no motion).
    #[test]
    fn history_risk_matches_its_closed_form_at_the_extremes() {
        let e = RawState {
            x: 0.0,
            y: 0.0,
            vx: 30.0,
            vy: 0.0,
            ax: 0.0,
            ay: 0.0,
            length: 4.0,
            width: 2.0,
            lane_or_psi: 3.0,
        };
        let j = RawState { x: 3.0, ..e };
        let (s, o) = history_risk(AuthorsDataset::HighD, &e, &j);
        assert!((s - 2f64.exp()).abs() < 1e-12, "{s}");
        assert_eq!(o, 0.0);
        // Far ahead and slower: nothing.
        let far = RawState {
            x: 500.0,
            vx: 20.0,
            ..e
        };
        assert!(history_risk(AuthorsDataset::HighD, &e, &far).0 < 1e-9);
        assert!(!highd_candidate(&e, &far));
        assert!(highd_candidate(&e, &j));
        // The authors' selection field has no motion mask: at exactly the ego's velocity its
        // objective term is 1 at any distance, so such a vehicle is a candidate (kept as
        // documented in docs/authors-checkpoints.md).
        assert!(highd_candidate(&e, &RawState { x: 500.0, ..e }));
    }

    /// The raw-axis signs undo the ingest's road frame: direction 1 flips x, direction 2 y.
    #[test]
    fn axis_signs_per_direction() {
        assert_eq!(
            AxisSigns::of(AuthorsDataset::HighD, 1),
            AxisSigns { sx: -1.0, sy: 1.0 }
        );
        assert_eq!(
            AxisSigns::of(AuthorsDataset::HighD, 2),
            AxisSigns { sx: 1.0, sy: -1.0 }
        );
    }
}
