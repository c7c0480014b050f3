//! Training windows (METHOD.md, Windows) from a `risk` table: the ego's history and future, its
//! nearest neighbours at t0 with their histories and horizon-end states, masks, keys, the
//! agent-centric frame, split, scenario and collision labels; streamed out in row groups.
use crate::split::split_of;
use crate::table::Table;
use crate::{Error, Result};
use arrow::array::{
    Array, ArrayRef, BooleanArray, FixedSizeListArray, Float32Array, Float64Array, Int32Array,
    Int64Array, RecordBatch, StringArray,
};
use arrow::datatypes::{DataType, SchemaRef};
use rayon::prelude::*;
use rhp_schemas::enums::{Dataset, Scenario};
use rhp_schemas::features::{
    DCA_CAP_M, FUTURE_STEPS, HISTORY_STEPS, HORIZON_STEPS, MISSING_ID, STEP_FEATURES, TCA_CAP_S,
    WINDOW_HZ,
};
use std::ops::Range;
use std::sync::Arc;

/// Windows per record batch (and per row group of the file).
pub const BATCH_WINDOWS: usize = 2048;

/// How windows are cut.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindowConfig {
    /// Neighbour slots N (> 0).
    pub neighbours: usize,
    /// Radius (m) within which neighbours are taken at t0.
    pub radius_m: f64,
    /// A window every `stride` steps of the recording's clock (> 0).
    pub stride: usize,
}

/// The risk columns of a `risk` table that windows use, one entry per row.
#[derive(Debug, Clone, Default)]
pub struct RiskFeatures {
    /// rs_total, rs_front, rs_rear, rs_left, rs_right, ro_total, ro_front, ro_rear, ro_left,
    /// ro_right per row (10 values each, row-major).
    pub fields: Vec<[f64; 10]>,
    /// Closest-approach time to the most critical neighbour (s).
    pub tca_s: Vec<Option<f64>>,
    /// Closest-approach distance to the most critical neighbour (m).
    pub dca_m: Vec<Option<f64>>,
    /// Earliest closest approach on a collision course (s).
    pub collision_tca_s: Vec<Option<f64>>,
}

impl RiskFeatures {
    /// Reads the risk columns of a table read from a `risk` file.
    pub fn from_table(table: &Table) -> Result<Self> {
        let b = table
            .batch
            .as_ref()
            .ok_or_else(|| Error::Usage("table without batch".into()))?;
        let col = |name: &str| -> Result<&Float64Array> {
            b.column_by_name(name)
                .and_then(|c| c.as_any().downcast_ref::<Float64Array>())
                .ok_or_else(|| Error::Input {
                    path: table.path.clone(),
                    message: format!("column `{name}` missing or not f64"),
                })
        };
        let names = [
            "rs_total", "rs_front", "rs_rear", "rs_left", "rs_right", "ro_total", "ro_front",
            "ro_rear", "ro_left", "ro_right",
        ];
        let cols: Vec<&Float64Array> = names.iter().map(|n| col(n)).collect::<Result<_>>()?;
        let fields = (0..b.num_rows())
            .map(|r| std::array::from_fn(|k| cols[k].value(r)))
            .collect();
        let opt = |name: &str| -> Result<Vec<Option<f64>>> {
            let c = col(name)?;
            Ok((0..c.len())
                .map(|r| c.is_valid(r).then(|| c.value(r)))
                .collect())
        };
        Ok(RiskFeatures {
            fields,
            tca_s: opt("tca_s")?,
            dca_m: opt("dca_m")?,
            collision_tca_s: opt("collision_tca_s")?,
        })
    }
}

/// One window to cut: the ego's run (range into the agent order) and t0's position in it.
#[derive(Debug, Clone, Copy)]
struct Candidate {
    run: usize,
    k: usize,
}

/// Everything the window builder looks up, computed once per file.
pub struct Windower<'a> {
    table: &'a Table,
    risk: &'a RiskFeatures,
    config: WindowConfig,
    dataset: Dataset,
    scenario: Vec<Scenario>,
    order: Vec<u32>,
    runs: Vec<Range<usize>>,
    run_of_row: Vec<u32>,
    pos_in_run: Vec<u32>,
    step_order: Vec<u32>,
    groups: Vec<Range<usize>>,
    group_of_row: Vec<u32>,
    frame_step: i64,
    max_id: Vec<i64>,
    candidates: Vec<Candidate>,
    schema: SchemaRef,
}

/// Rotation of a road-frame vector into the agent-centric frame of heading `h` (cos, sin).
#[inline]
fn rot(c: f64, s: f64, x: f64, y: f64) -> (f64, f64) {
    (c * x + s * y, -s * x + c * y)
}

impl<'a> Windower<'a> {
    /// Prepares the orders, the step of the frame clock and the windows to cut; `scenario`
    /// gives the label of each recording of the table (`table.recordings` order). Errors: a
    /// repeated (agent, frame), or tracks not at 5 Hz.
    pub fn new(
        table: &'a Table,
        risk: &'a RiskFeatures,
        config: WindowConfig,
        dataset: Dataset,
        scenario: Vec<Scenario>,
    ) -> Result<Self> {
        if scenario.len() != table.recordings.len() {
            return Err(Error::Usage(format!(
                "{} scenario labels for {} recordings",
                scenario.len(),
                table.recordings.len()
            )));
        }
        let (order, runs) = table.agent_runs()?;
        let n = table.len();
        let mut run_of_row = vec![0u32; n];
        let mut pos_in_run = vec![0u32; n];
        for (ri, run) in runs.iter().enumerate() {
            for (p, &row) in order[run.clone()].iter().enumerate() {
                run_of_row[row as usize] = ri as u32;
                pos_in_run[row as usize] = p as u32;
            }
        }
        let (step_order, groups) = table.step_groups();
        let mut group_of_row = vec![0u32; n];
        for (gi, g) in groups.iter().enumerate() {
            for &row in &step_order[g.clone()] {
                group_of_row[row as usize] = gi as u32;
            }
        }
        // The frame step: the smallest frame difference within one agent's run.
        let mut frame_step = i64::MAX;
        let mut dt = None;
        for run in &runs {
            for w in order[run.clone()].windows(2) {
                let (a, b) = (w[0] as usize, w[1] as usize);
                let df = table.frame[b] - table.frame[a];
                if df < frame_step {
                    frame_step = df;
                    dt = Some((table.t[b] - table.t[a], a));
                }
            }
        }
        if let Some((dt, row)) = dt
            && (dt - 1.0 / WINDOW_HZ).abs() > 1e-3
        {
            return Err(Error::Input {
                path: table.path.clone(),
                message: format!(
                    "row {row}: consecutive steps are {dt:.4} s apart; windows need tracks at {WINDOW_HZ} Hz (re-run ingest with --hz 5)"
                ),
            });
        }
        let mut max_id = vec![i64::MIN; table.recordings.len()];
        let mut min_frame = vec![i64::MAX; table.recordings.len()];
        let mut has_ego = vec![false; table.recordings.len()];
        for r in 0..n {
            let k = table.rec[r] as usize;
            max_id[k] = max_id[k].max(table.agent_id[r]);
            min_frame[k] = min_frame[k].min(table.frame[r]);
            has_ego[k] |= table.is_ego[r];
        }
        let mut candidates = Vec::new();
        if frame_step != i64::MAX {
            let span = (HISTORY_STEPS - 1 + FUTURE_STEPS) as i64 * frame_step;
            for (ri, run) in runs.iter().enumerate() {
                let rows = &order[run.clone()];
                let first = rows[0] as usize;
                let rec = table.rec[first] as usize;
                // SHRP2: only the instrumented vehicle is an ego where the recording has one.
                if has_ego[rec] && !table.is_ego[first] {
                    continue;
                }
                if rows.len() < HISTORY_STEPS + FUTURE_STEPS {
                    continue;
                }
                for k in HISTORY_STEPS - 1..rows.len() - FUTURE_STEPS {
                    let f0 = table.frame[rows[k] as usize];
                    let start = table.frame[rows[k + 1 - HISTORY_STEPS] as usize];
                    let end = table.frame[rows[k + FUTURE_STEPS] as usize];
                    let offset = f0 - min_frame[rec];
                    if end - start == span
                        && offset % frame_step == 0
                        && (offset / frame_step) % config.stride as i64 == 0
                    {
                        candidates.push(Candidate { run: ri, k });
                    }
                }
            }
        }
        Ok(Windower {
            table,
            risk,
            config,
            dataset,
            scenario,
            order,
            runs,
            run_of_row,
            pos_in_run,
            step_order,
            groups,
            group_of_row,
            frame_step,
            max_id,
            candidates,
            schema: rhp_schemas::features::windows_schema(config.neighbours),
        })
    }

    /// Number of windows this file gives.
    pub fn len(&self) -> usize {
        self.candidates.len()
    }

    /// Whether the file gives no window.
    pub fn is_empty(&self) -> bool {
        self.candidates.is_empty()
    }

    /// The windows schema.
    pub fn schema(&self) -> &SchemaRef {
        &self.schema
    }

    /// Builds every batch and hands each to `sink` in order, building up to `parallel` batches
    /// at a time on the rayon pool (memory: about `parallel` batches).
    pub fn for_each_batch(
        &self,
        parallel: usize,
        mut sink: impl FnMut(RecordBatch) -> Result<()>,
    ) -> Result<()> {
        let chunks: Vec<&[Candidate]> = self.candidates.chunks(BATCH_WINDOWS).collect();
        for group in chunks.chunks(parallel.max(1)) {
            let batches: Vec<Result<RecordBatch>> =
                group.par_iter().map(|c| self.batch(c)).collect();
            for b in batches {
                sink(b?)?;
            }
        }
        Ok(())
    }

    /// The row of `run` at `frame`, if the agent has one.
    fn row_at(&self, run: usize, near_pos: i64, frame: i64) -> Option<usize> {
        let rows = &self.order[self.runs[run].clone()];
        if near_pos >= 0 && (near_pos as usize) < rows.len() {
            let r = rows[near_pos as usize] as usize;
            if self.table.frame[r] == frame {
                return Some(r);
            }
        }
        rows.binary_search_by_key(&frame, |&r| self.table.frame[r as usize])
            .ok()
            .map(|p| rows[p] as usize)
    }

    /// Writes the per-step features of `row` into `out` (agent frame of origin `o`, cos/sin `cs`).
    fn features(&self, row: usize, o: (f64, f64), cs: (f64, f64), out: &mut [f32]) {
        let t = self.table;
        let (c, s) = cs;
        let (x, y) = rot(c, s, t.x[row] - o.0, t.y[row] - o.1);
        let (vx, vy) = rot(c, s, t.vx[row], t.vy[row]);
        let (ax, ay) = rot(c, s, t.ax[row], t.ay[row]);
        out[0] = x as f32;
        out[1] = y as f32;
        out[2] = vx as f32;
        out[3] = vy as f32;
        out[4] = ax as f32;
        out[5] = ay as f32;
        for (k, v) in self.risk.fields[row].iter().enumerate() {
            out[6 + k] = *v as f32;
        }
        out[16] = self.risk.tca_s[row].map_or(TCA_CAP_S, |v| v.clamp(0.0, TCA_CAP_S)) as f32;
        out[17] = self.risk.dca_m[row].map_or(DCA_CAP_M, |v| v.clamp(0.0, DCA_CAP_M)) as f32;
        out[18] = t.class[row];
        out[19] = t.lane_id[row].map_or(MISSING_ID as f32, |l| l as f32);
        out[20] = 1.0;
    }

    fn state(&self, row: usize, o: (f64, f64), cs: (f64, f64), out: &mut [f32]) {
        let t = self.table;
        let (c, s) = cs;
        let (x, y) = rot(c, s, t.x[row] - o.0, t.y[row] - o.1);
        let (vx, vy) = rot(c, s, t.vx[row], t.vy[row]);
        out[0] = x as f32;
        out[1] = y as f32;
        out[2] = vx as f32;
        out[3] = vy as f32;
    }

    /// The nearest `n` vehicles on the ego's road at t0 within the radius (nearest first; ties by id).
    fn neighbours(&self, r0: usize) -> Vec<usize> {
        let t = self.table;
        let g = &self.groups[self.group_of_row[r0] as usize];
        let rows = &self.step_order[g.clone()];
        let rad = self.config.radius_m;
        let lo = rows.partition_point(|&r| t.x[r as usize] < t.x[r0] - rad);
        let mut near: Vec<(f64, i64, usize)> = Vec::new();
        for &r in &rows[lo..] {
            let r = r as usize;
            if t.x[r] > t.x[r0] + rad {
                break;
            }
            let d = (t.x[r] - t.x[r0]).hypot(t.y[r] - t.y[r0]);
            if r != r0 && d <= rad {
                near.push((d, t.agent_id[r], r));
            }
        }
        near.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        near.truncate(self.config.neighbours);
        near.into_iter().map(|n| n.2).collect()
    }

    fn batch(&self, cands: &[Candidate]) -> Result<RecordBatch> {
        let t = self.table;
        let n = self.config.neighbours;
        let (h, fut, e, nf) = (
            HISTORY_STEPS,
            FUTURE_STEPS,
            HORIZON_STEPS.len(),
            STEP_FEATURES.len(),
        );
        let m = cands.len();
        let mut ego_hist = vec![0f32; m * h * nf];
        let mut nbr_hist = vec![0f32; m * n * h * nf];
        let mut nbr_hist_mask = vec![0f32; m * n * h];
        let mut ego_future = vec![0f32; m * fut * 4];
        let mut nbr_end = vec![0f32; m * n * e * 4];
        let mut nbr_end_mask = vec![0f32; m * n * e];
        let mut classes = vec![MISSING_ID as f32; m * (n + 1)];
        let mut lanes = vec![MISSING_ID as f32; m * (n + 1)];
        let mut lengths = vec![0f32; m * (n + 1)];
        let mut widths = vec![0f32; m * (n + 1)];
        let mut nbr_ids = vec![MISSING_ID; m * n];
        let mut keys = Keys::with_capacity(m);
        for (w, cand) in cands.iter().enumerate() {
            let run = &self.runs[cand.run];
            let rows = &self.order[run.clone()];
            let r0 = rows[cand.k] as usize;
            let o = (t.x[r0], t.y[r0]);
            let hd = t.heading[r0];
            let cs = (hd.cos(), hd.sin());
            let f0 = t.frame[r0];
            for s in 0..h {
                let row = rows[cand.k + 1 + s - h] as usize;
                let at = (w * h + s) * nf;
                self.features(row, o, cs, &mut ego_hist[at..at + nf]);
            }
            for s in 0..fut {
                let row = rows[cand.k + 1 + s] as usize;
                let at = (w * fut + s) * 4;
                self.state(row, o, cs, &mut ego_future[at..at + 4]);
            }
            let per = n + 1;
            classes[w * per] = t.class[r0];
            lanes[w * per] = t.lane_id[r0].map_or(MISSING_ID as f32, |l| l as f32);
            lengths[w * per] = t.length[r0] as f32;
            widths[w * per] = t.width[r0] as f32;
            let nbrs = self.neighbours(r0);
            for (slot, &j0) in nbrs.iter().enumerate() {
                let jrun = self.run_of_row[j0] as usize;
                let p0 = self.pos_in_run[j0] as i64;
                nbr_ids[w * n + slot] = t.agent_id[j0];
                classes[w * per + 1 + slot] = t.class[j0];
                lanes[w * per + 1 + slot] = t.lane_id[j0].map_or(MISSING_ID as f32, |l| l as f32);
                lengths[w * per + 1 + slot] = t.length[j0] as f32;
                widths[w * per + 1 + slot] = t.width[j0] as f32;
                for s in 0..h {
                    let back = (h - 1 - s) as i64;
                    if let Some(row) = self.row_at(jrun, p0 - back, f0 - back * self.frame_step) {
                        let at = ((w * n + slot) * h + s) * nf;
                        self.features(row, o, cs, &mut nbr_hist[at..at + nf]);
                        nbr_hist_mask[(w * n + slot) * h + s] = 1.0;
                    }
                }
                for (q, &step) in HORIZON_STEPS.iter().enumerate() {
                    let ahead = step as i64;
                    if let Some(row) = self.row_at(jrun, p0 + ahead, f0 + ahead * self.frame_step) {
                        let at = ((w * n + slot) * e + q) * 4;
                        self.state(row, o, cs, &mut nbr_end[at..at + 4]);
                        nbr_end_mask[(w * n + slot) * e + q] = 1.0;
                    }
                }
            }
            let rec = t.rec[r0] as usize;
            let ctca = self.risk.collision_tca_s[r0];
            keys.push(Key {
                recording: rec,
                ego_id: t.agent_id[r0],
                t0_frame: f0,
                t0_s: t.t[r0],
                road: t.road[r0],
                origin: o,
                heading: hd,
                split: split_of(
                    self.dataset,
                    &t.recordings[rec],
                    t.agent_id[r0],
                    self.max_id[rec],
                ),
                c5: ctca.is_some_and(|c| c <= 5.0),
                c10: ctca.is_some_and(|c| c <= 10.0),
                num_neighbours: nbrs.len() as i32,
            });
        }
        let list = |values: Vec<f32>, size: usize| -> Result<ArrayRef> {
            let field = Arc::new(arrow::datatypes::Field::new(
                "item",
                DataType::Float32,
                false,
            ));
            FixedSizeListArray::try_new(
                field,
                size as i32,
                Arc::new(Float32Array::from(values)),
                None,
            )
            .map(|a| Arc::new(a) as ArrayRef)
            .map_err(|source| Error::Arrow {
                context: "windows tensor column".into(),
                source,
            })
        };
        let ids_field = Arc::new(arrow::datatypes::Field::new("item", DataType::Int64, false));
        let nbr_ids: ArrayRef = Arc::new(
            FixedSizeListArray::try_new(
                ids_field,
                n as i32,
                Arc::new(Int64Array::from(nbr_ids)),
                None,
            )
            .map_err(|source| Error::Arrow {
                context: "windows nbr_ids".into(),
                source,
            })?,
        );
        let mut cols: Vec<ArrayRef> = Vec::with_capacity(self.schema.fields().len());
        let ds = self.dataset.as_str();
        cols.push(Arc::new(StringArray::from(vec![ds; m])));
        cols.push(Arc::new(StringArray::from(
            keys.0
                .iter()
                .map(|k| t.recordings[k.recording].as_str())
                .collect::<Vec<_>>(),
        )));
        cols.push(Arc::new(Int64Array::from(keys.map(|k| k.ego_id))));
        cols.push(Arc::new(Int64Array::from(keys.map(|k| k.t0_frame))));
        cols.push(Arc::new(Float64Array::from(keys.map(|k| k.t0_s))));
        cols.push(Arc::new(Int32Array::from(keys.map(|k| k.road))));
        cols.push(Arc::new(Float64Array::from(keys.map(|k| k.origin.0))));
        cols.push(Arc::new(Float64Array::from(keys.map(|k| k.origin.1))));
        cols.push(Arc::new(Float64Array::from(keys.map(|k| k.heading))));
        cols.push(Arc::new(StringArray::from(keys.map(|k| k.split.as_str()))));
        cols.push(Arc::new(StringArray::from(
            keys.map(|k| self.scenario[k.recording].as_str()),
        )));
        cols.push(Arc::new(BooleanArray::from(keys.map(|k| k.c5))));
        cols.push(Arc::new(BooleanArray::from(keys.map(|k| k.c10))));
        cols.push(Arc::new(Int32Array::from(keys.map(|k| k.num_neighbours))));
        cols.push(nbr_ids);
        cols.push(list(ego_hist, h * nf)?);
        cols.push(list(nbr_hist, n * h * nf)?);
        cols.push(list(nbr_hist_mask, n * h)?);
        cols.push(list(ego_future, fut * 4)?);
        cols.push(list(nbr_end, n * e * 4)?);
        cols.push(list(nbr_end_mask, n * e)?);
        cols.push(list(classes, n + 1)?);
        cols.push(list(lanes, n + 1)?);
        cols.push(list(lengths, n + 1)?);
        cols.push(list(widths, n + 1)?);
        RecordBatch::try_new(self.schema.clone(), cols).map_err(|source| Error::Arrow {
            context: format!("{}: windows batch", t.path.display()),
            source,
        })
    }
}

struct Key {
    recording: usize,
    ego_id: i64,
    t0_frame: i64,
    t0_s: f64,
    road: i32,
    origin: (f64, f64),
    heading: f64,
    split: rhp_schemas::enums::Split,
    c5: bool,
    c10: bool,
    num_neighbours: i32,
}

struct Keys(Vec<Key>);

impl Keys {
    fn with_capacity(n: usize) -> Self {
        Keys(Vec::with_capacity(n))
    }
    fn push(&mut self, k: Key) {
        self.0.push(k);
    }
    fn map<T>(&self, f: impl Fn(&Key) -> T) -> Vec<T> {
        self.0.iter().map(f).collect()
    }
}
