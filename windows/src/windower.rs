//! Training windows (METHOD.md, Windows) from a `risk` table: the ego's history and future, its
//! nearest neighbours at t0 with their histories and horizon-end states, masks, keys, the
//! agent-centric frame, split, scenario and collision labels; streamed out in row groups.
use crate::paper_neighbours::{FrameState, Offered};
use crate::split::split_of;
use crate::{Error, Result};
use arrow::array::{
    Array, ArrayRef, BooleanArray, FixedSizeListArray, Float32Array, Float64Array, Int32Array,
    Int64Array, RecordBatch, StringArray,
};
use arrow::datatypes::{DataType, SchemaRef};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_writer::{ArrowColumnChunk, ArrowRowGroupWriterFactory, compute_leaves};
use parquet::basic::{Compression, Encoding, ZstdLevel};
use parquet::column::writer::{ColumnCloseResult, get_column_writer};
use parquet::data_type::{ByteArray, DataType as ParquetType, FloatType};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::{EnabledStatistics, WriterProperties, WriterPropertiesPtr};
use parquet::file::writer::{SerializedPageWriter, TrackedWrite};
use parquet::schema::types::{ColumnDescPtr, ColumnPath};
use rayon::prelude::*;
use rhp_schemas::artifact::{CONFIG_KEY, SCHEMA_KEY};
use rhp_schemas::enums::{Anchors, Dataset, NeighbourSelection, Scenario};
use rhp_schemas::features::{
    DCA_CAP_M, FUTURE_STEPS, HISTORY_STEPS, HORIZON_STEPS, MISSING_ID, STEP_FEATURES, Sampling,
    TCA_CAP_S, WINDOW_HZ, window_tensors,
};
use rhp_schemas::geometry::AgentFrame;
use rhp_schemas::table::Table;
use std::borrow::Cow;
use std::ops::Range;
use std::path::Path;
use std::sync::Arc;

/// The names of a state's values (`ego_future`, `nbr_end`), in order.
const STATE: [&str; 4] = ["x", "y", "vx", "vy"];

/// Windows per record batch (and per row group of the file).
pub const BATCH_WINDOWS: usize = 2048;

/// How windows are cut.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindowConfig {
    /// Neighbour slots N (> 0).
    pub neighbours: usize,
    /// Radius (m) within which the nearest neighbours are taken at t0 (not used by the
    /// authors' selection, whose candidate rule bounds the distance).
    pub radius_m: f64,
    /// A window every `stride` anchors (> 0): 5 Hz steps with [`Anchors::Window`], track
    /// frames with [`Anchors::EveryFrame`].
    pub stride: usize,
    /// Which frames anchor a window, and how the neighbours are chosen.
    pub sampling: Sampling,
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
            .ok_or_else(|| Error::usage("table without batch".into()))?;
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
    /// Borrowed by the dense writer, owned by the assembler (which outlives its caller's read).
    table: Cow<'a, Table>,
    risk: Cow<'a, RiskFeatures>,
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
    /// Track rows per window step (1 for 5 Hz tracks, 5 for highD at 25 Hz).
    ratio: usize,
    /// Frames per window step (0.2 s).
    window_step: i64,
    max_id: Vec<i64>,
    candidates: Vec<Candidate>,
    schema: SchemaRef,
}

impl<'a> Windower<'a> {
    /// Prepares the orders, the step of the frame clock and the windows to cut; `scenario`
    /// gives the label of each recording of the table (`table.recordings` order). Tracks may be
    /// at 5 Hz or at a whole multiple of it (raw rate: highD 25 Hz, SHRP2 10 Hz); the windows'
    /// steps are 5 Hz either way. Errors: a repeated (agent, frame), tracks at another rate,
    /// or anchors on every frame of 5 Hz tracks (they need raw-rate tracks).
    pub fn new(
        table: &'a Table,
        risk: &'a RiskFeatures,
        config: WindowConfig,
        dataset: Dataset,
        scenario: Vec<Scenario>,
    ) -> Result<Self> {
        Self::build(
            Cow::Borrowed(table),
            Cow::Borrowed(risk),
            config,
            dataset,
            scenario,
        )
    }

    /// [`new`](Self::new) over a table and risk columns it owns: a windower that lives as long
    /// as its holder wants (the [`crate::assemble::Assembler`] of a keys file).
    pub fn owning(
        table: Table,
        risk: RiskFeatures,
        config: WindowConfig,
        dataset: Dataset,
        scenario: Vec<Scenario>,
    ) -> Result<Windower<'static>> {
        Windower::build(
            Cow::Owned(table),
            Cow::Owned(risk),
            config,
            dataset,
            scenario,
        )
    }

    fn build(
        table_data: Cow<'a, Table>,
        risk: Cow<'a, RiskFeatures>,
        config: WindowConfig,
        dataset: Dataset,
        scenario: Vec<Scenario>,
    ) -> Result<Self> {
        let table: &Table = &table_data;
        if scenario.len() != table.recordings.len() {
            return Err(Error::usage(format!(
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
        let step_s = 1.0 / WINDOW_HZ;
        let mut ratio = 1usize;
        let mut fps = 0.0;
        if let Some((dt, row)) = dt {
            let r = (step_s / dt).round();
            if !(r >= 1.0 && (dt * r - step_s).abs() <= 1e-3) {
                return Err(Error::Input {
                    path: table.path.clone(),
                    message: format!(
                        "row {row}: consecutive steps are {dt:.4} s apart; windows need tracks at {WINDOW_HZ} Hz or a whole multiple of it (re-run ingest with --hz 5, or at the source rate)"
                    ),
                });
            }
            ratio = r as usize;
            fps = frame_step as f64 / dt;
        }
        if config.sampling.anchors == Anchors::EveryFrame && dt.is_some() && ratio == 1 {
            return Err(Error::Input {
                path: table.path.clone(),
                message: format!(
                    "anchors on every frame need tracks at the source rate (rhp-ingest --hz 25 for highD, --hz 10 for SHRP2); these are at {WINDOW_HZ} Hz, whose frames are the default anchors already"
                ),
            });
        }
        let window_step = if frame_step == i64::MAX {
            1
        } else {
            frame_step * ratio as i64
        };
        let nrec = table.recordings.len();
        let mut max_id = vec![i64::MIN; nrec];
        let mut min_frame = vec![i64::MAX; nrec];
        let mut has_ego = vec![false; nrec];
        // The frame at t = 0 of each recording's clock: 5 Hz anchors of raw-rate tracks are the
        // frames a 5 Hz decimation keeps, whole 0.2 s steps from it.
        let mut clock_origin: Vec<Option<i64>> = vec![None; nrec];
        for r in 0..n {
            let k = table.rec[r] as usize;
            max_id[k] = max_id[k].max(table.agent_id[r]);
            min_frame[k] = min_frame[k].min(table.frame[r]);
            has_ego[k] |= table.is_ego[r];
            if clock_origin[k].is_none() {
                clock_origin[k] = Some(table.frame[r] - (table.t[r] * fps).round() as i64);
            }
        }
        // The first 5 Hz frame of each recording (its first frame for 5 Hz tracks).
        let on_grid = |rec: usize, f: i64| {
            ratio == 1 || (f - clock_origin[rec].unwrap_or(0)).rem_euclid(window_step) == 0
        };
        let mut grid_min = vec![i64::MAX; nrec];
        for r in 0..n {
            let k = table.rec[r] as usize;
            if on_grid(k, table.frame[r]) {
                grid_min[k] = grid_min[k].min(table.frame[r]);
            }
        }
        let stride = config.stride as i64;
        let mut candidates = Vec::new();
        if frame_step != i64::MAX {
            let span = (HISTORY_STEPS - 1 + FUTURE_STEPS) as i64 * window_step;
            let (back, ahead) = ((HISTORY_STEPS - 1) * ratio, FUTURE_STEPS * ratio);
            for (ri, run) in runs.iter().enumerate() {
                let rows = &order[run.clone()];
                let first = rows[0] as usize;
                let rec = table.rec[first] as usize;
                // SHRP2: only the instrumented vehicle is an ego where the recording has one.
                if has_ego[rec] && !table.is_ego[first] {
                    continue;
                }
                if rows.len() <= back + ahead {
                    continue;
                }
                for k in back..rows.len() - ahead {
                    let f0 = table.frame[rows[k] as usize];
                    let start = table.frame[rows[k - back] as usize];
                    let end = table.frame[rows[k + ahead] as usize];
                    if end - start != span {
                        continue;
                    }
                    let anchor = match config.sampling.anchors {
                        Anchors::Window => {
                            let offset = f0 - grid_min[rec];
                            on_grid(rec, f0)
                                && offset % window_step == 0
                                && (offset / window_step) % stride == 0
                        }
                        Anchors::EveryFrame => {
                            let offset = f0 - min_frame[rec];
                            offset % frame_step == 0 && (offset / frame_step) % stride == 0
                        }
                    };
                    if anchor {
                        candidates.push(Candidate { run: ri, k });
                    }
                }
            }
        }
        Ok(Windower {
            table: table_data,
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
            ratio,
            window_step,
            max_id,
            candidates,
            schema: rhp_schemas::features::windows_schema(config.neighbours),
        })
    }

    /// The file the table was read from.
    pub fn path(&self) -> &Path {
        &self.table.path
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

    /// Writes every window to `path` atomically as one Parquet file, a row group per batch of
    /// [`BATCH_WINDOWS`]: up to `parallel` batches at a time are built and encoded (column
    /// chunks compressed in memory) on the rayon pool, then appended to the file in order, so
    /// encoding, most of the stage's time, runs on every core rather than on one writer thread.
    /// `props` come from [`writer_properties`]. Returns the row count.
    pub fn write_file(&self, path: &Path, props: WriterProperties, parallel: usize) -> Result<u64> {
        let pq = |source| parquet_error(path, source);
        let parallel = parallel.max(1);
        let chunks: Vec<&[Candidate]> = self.candidates.chunks(BATCH_WINDOWS).collect();
        // write_atomic speaks the store's error type: a features error is kept aside and
        // returned as itself.
        let mut inner: Option<Error> = None;
        let written = rhp_schemas::runtime::atomic::write_atomic(path, |w| {
            let run = || -> Result<u64> {
                let writer =
                    ArrowWriter::try_new(w, self.schema.clone(), Some(props)).map_err(pq)?;
                let (mut file, factory) = writer.into_serialized_writer().map_err(pq)?;
                let plan = EncodePlan::new(
                    &self.schema,
                    file.schema_descr().columns(),
                    file.properties().clone(),
                )?;
                let mut rows = 0u64;
                for (g, group) in chunks.chunks(parallel).enumerate() {
                    let encoded: Vec<Result<Vec<Chunk>>> = group
                        .par_iter()
                        .enumerate()
                        .map(|(i, c)| self.encode(&factory, &plan, g * parallel + i, c, path))
                        .collect();
                    for (c, cols) in group.iter().zip(encoded) {
                        let mut rg = file.next_row_group().map_err(pq)?;
                        for col in cols? {
                            match col {
                                Chunk::Arrow(chunk) => chunk.append_to_row_group(&mut rg),
                                Chunk::Direct(bytes, close) => {
                                    rg.append_column(&in_memory(bytes, ByteArray::set_data), close)
                                }
                            }
                            .map_err(pq)?;
                        }
                        rg.close().map_err(pq)?;
                        rows += c.len() as u64;
                    }
                }
                file.close().map_err(pq)?;
                Ok(rows)
            };
            run().map_err(|e| match e {
                Error::Store(s) => s,
                other => {
                    let text = other.to_string();
                    inner = Some(other);
                    rhp_schemas::Error::Usage(text)
                }
            })
        });
        match (written, inner) {
            (Err(_), Some(e)) => Err(e),
            (w, _) => Ok(w?),
        }
    }

    /// Builds the windows of `cands` and encodes them into the column chunks of row group
    /// `index`: the key columns through arrow-rs, the f32 tensors straight from this thread's
    /// reused buffers (no arrow arrays, no fresh zeroed allocation per batch).
    fn encode(
        &self,
        factory: &ArrowRowGroupWriterFactory,
        plan: &EncodePlan,
        index: usize,
        cands: &[Candidate],
        path: &Path,
    ) -> Result<Vec<Chunk>> {
        let pq = |source| parquet_error(path, source);
        // Taken out of (not borrowed from) the thread's slot, so nothing can observe it in use.
        let mut tensors = SCRATCH.with(|c| c.take());
        let keys = self.fill(cands, None, &mut tensors);
        let result = (|| {
            let keys = keys?;
            let mut key_cols = self.key_columns(&keys, &tensors.nbr_ids)?.into_iter();
            let mut tensor_cols = tensors.columns(self.config.neighbours).into_iter();
            let writers = factory.create_column_writers(index).map_err(pq)?;
            let mut out = Vec::with_capacity(writers.len());
            for ((field, mut writer), direct) in
                self.schema.fields().iter().zip(writers).zip(&plan.direct)
            {
                match direct {
                    Some(descr) => {
                        let (values, size) = tensor_cols.next().ok_or_else(|| {
                            Error::usage(format!("windows: no tensor for `{}`", field.name()))
                        })?;
                        let (bytes, close) = plan.encode_f32(descr, values, size).map_err(pq)?;
                        out.push(Chunk::Direct(bytes, close));
                    }
                    None => {
                        let column = key_cols.next().ok_or_else(|| {
                            Error::usage(format!("windows: no column for `{}`", field.name()))
                        })?;
                        for leaf in compute_leaves(field, &column).map_err(pq)? {
                            writer.write(&leaf).map_err(pq)?;
                        }
                        out.push(Chunk::Arrow(writer.close().map_err(pq)?));
                    }
                }
            }
            Ok(out)
        })();
        SCRATCH.with(|c| c.set(tensors));
        result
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

    /// Writes the per-step features of `row` into `out`, in the window's agent frame `frame`.
    fn features(&self, row: usize, frame: &AgentFrame, out: &mut [f32]) {
        let t: &Table = &self.table;
        let (x, y) = frame.point(t.x[row], t.y[row]);
        let (vx, vy) = frame.vector(t.vx[row], t.vy[row]);
        let (ax, ay) = frame.vector(t.ax[row], t.ay[row]);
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

    /// Writes the state (x, y, vx, vy) of `row` into `out`, in the window's agent frame `frame`.
    fn state(&self, row: usize, frame: &AgentFrame, out: &mut [f32]) {
        let t: &Table = &self.table;
        let (x, y) = frame.point(t.x[row], t.y[row]);
        let (vx, vy) = frame.vector(t.vx[row], t.vy[row]);
        out[0] = x as f32;
        out[1] = y as f32;
        out[2] = vx as f32;
        out[3] = vy as f32;
    }

    /// The neighbours of the window of ego row `r0` by the configured selection (nearest
    /// first; ties by id).
    fn neighbours(&self, r0: usize) -> Vec<usize> {
        match self.config.sampling.neighbours {
            NeighbourSelection::Nearest => self.nearest(r0),
            NeighbourSelection::PaperSlots => self.paper_slots(r0),
        }
    }

    /// The authors' selection ([`crate::paper_neighbours::select`]) among every vehicle on the
    /// ego's road at t0, in the ego's agent-centric frame.
    fn paper_slots(&self, r0: usize) -> Vec<usize> {
        let t: &Table = &self.table;
        let g = &self.groups[self.group_of_row[r0] as usize];
        let frame = AgentFrame::new(t.x[r0], t.y[r0], t.heading[r0]);
        let state = |r: usize| {
            let (x, y) = frame.point(t.x[r], t.y[r]);
            let (vx, vy) = frame.vector(t.vx[r], t.vy[r]);
            FrameState {
                x,
                y,
                vx,
                vy,
                length: t.length[r],
                width: t.width[r],
            }
        };
        let mut rows = Vec::with_capacity(g.len());
        let mut offered = Vec::with_capacity(g.len());
        for &r in &self.step_order[g.clone()] {
            let r = r as usize;
            if r != r0 {
                rows.push(r);
                offered.push(Offered {
                    id: t.agent_id[r],
                    lane: t.lane_id[r],
                    state: state(r),
                });
            }
        }
        crate::paper_neighbours::select(&state(r0), t.lane_id[r0], &offered, self.config.neighbours)
            .into_iter()
            .map(|i| rows[i])
            .collect()
    }

    /// The nearest `n` vehicles on the ego's road at t0 within the radius (nearest first; ties by id).
    fn nearest(&self, r0: usize) -> Vec<usize> {
        let t: &Table = &self.table;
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

    /// `Ok` when every value the window of ego row `r0` took from track row `row` into tensor
    /// `tensor` (the values `values`, named by `names`) is finite; otherwise the error naming
    /// the recording, the window and the source row. A finite input can still give `inf` here:
    /// a huge coordinate overflows the f32 of the windows, or a difference of two overflows.
    fn finite(
        &self,
        r0: usize,
        row: usize,
        tensor: &str,
        names: &[&str],
        values: &[f32],
    ) -> Result<()> {
        if values.iter().all(|v| v.is_finite()) {
            return Ok(());
        }
        let t: &Table = &self.table;
        let k = values.iter().position(|v| !v.is_finite()).unwrap_or(0);
        let name = names.get(k).copied().unwrap_or("value");
        Err(Error::Input {
            path: t.path.clone(),
            message: format!(
                "recording `{}`: the window of agent {} at frame {} would hold {} in `{tensor}` \
                 (`{name}`), computed from row {row} of this file (agent {}, frame {}; x {:?}, \
                 y {:?}, vx {:?}, vy {:?}, ax {:?}, ay {:?}, length {:?}, width {:?}): refused, \
                 not written \
                 (a value beyond the f32 range, or an overflow of the values above)",
                t.recordings[t.rec[r0] as usize],
                t.agent_id[r0],
                t.frame[r0],
                values[k],
                t.agent_id[row],
                t.frame[row],
                t.x[row],
                t.y[row],
                t.vx[row],
                t.vy[row],
                t.ax[row],
                t.ay[row],
                t.length[row],
                t.width[row],
            ),
        })
    }

    /// Writes the windows of `cands` into `out` (resized to fit; every value is written, so
    /// the previous contents do not matter) and returns their keys; the neighbours are the
    /// configured selection's, or `given[w]` (rows at t0) for window `w` where given. A value
    /// that is not finite is an error naming the recording and its source row ([`Self::finite`]):
    /// nothing non-finite is ever written.
    fn fill(
        &self,
        cands: &[Candidate],
        given: Option<&[Vec<usize>]>,
        out: &mut Tensors,
    ) -> Result<Keys> {
        let t: &Table = &self.table;
        let n = self.config.neighbours;
        let (h, fut, e, nf) = (
            HISTORY_STEPS,
            FUTURE_STEPS,
            HORIZON_STEPS.len(),
            STEP_FEATURES.len(),
        );
        let m = cands.len();
        let per = n + 1;
        out.resize(m, n);
        let mut keys = Keys::with_capacity(m);
        for (w, cand) in cands.iter().enumerate() {
            // This window's slices of every tensor, reset to the padding values (the window's
            // few KB are in cache, so the reset costs little next to a pass over the batch).
            let ego_hist = &mut out.ego_hist[w * h * nf..(w + 1) * h * nf];
            let nbr_hist = &mut out.nbr_hist[w * n * h * nf..(w + 1) * n * h * nf];
            let nbr_hist_mask = &mut out.nbr_hist_mask[w * n * h..(w + 1) * n * h];
            let ego_future = &mut out.ego_future[w * fut * 4..(w + 1) * fut * 4];
            let nbr_end = &mut out.nbr_end[w * n * e * 4..(w + 1) * n * e * 4];
            let nbr_end_mask = &mut out.nbr_end_mask[w * n * e..(w + 1) * n * e];
            let classes = &mut out.classes[w * per..(w + 1) * per];
            let lanes = &mut out.lanes[w * per..(w + 1) * per];
            let lengths = &mut out.lengths[w * per..(w + 1) * per];
            let widths = &mut out.widths[w * per..(w + 1) * per];
            let nbr_ids = &mut out.nbr_ids[w * n..(w + 1) * n];
            ego_hist.fill(0.0);
            nbr_hist.fill(0.0);
            nbr_hist_mask.fill(0.0);
            ego_future.fill(0.0);
            nbr_end.fill(0.0);
            nbr_end_mask.fill(0.0);
            classes.fill(MISSING_ID as f32);
            lanes.fill(MISSING_ID as f32);
            lengths.fill(0.0);
            widths.fill(0.0);
            nbr_ids.fill(MISSING_ID);
            let run = &self.runs[cand.run];
            let rows = &self.order[run.clone()];
            let r0 = rows[cand.k] as usize;
            let frame = AgentFrame::new(t.x[r0], t.y[r0], t.heading[r0]);
            let f0 = t.frame[r0];
            let q = self.ratio;
            for s in 0..h {
                let row = rows[cand.k - (h - 1 - s) * q] as usize;
                let at = &mut ego_hist[s * nf..(s + 1) * nf];
                self.features(row, &frame, at);
                self.finite(r0, row, "ego_hist", &STEP_FEATURES, at)?;
            }
            for s in 0..fut {
                let row = rows[cand.k + (1 + s) * q] as usize;
                let at = &mut ego_future[s * 4..(s + 1) * 4];
                self.state(row, &frame, at);
                self.finite(r0, row, "ego_future", &STATE, at)?;
            }
            classes[0] = t.class[r0];
            lanes[0] = t.lane_id[r0].map_or(MISSING_ID as f32, |l| l as f32);
            lengths[0] = t.length[r0] as f32;
            widths[0] = t.width[r0] as f32;
            self.finite(r0, r0, "lengths", &["length"], &lengths[..1])?;
            self.finite(r0, r0, "widths", &["width"], &widths[..1])?;
            let nbrs = match given {
                Some(g) => g[w].clone(),
                None => self.neighbours(r0),
            };
            for (slot, &j0) in nbrs.iter().enumerate() {
                let jrun = self.run_of_row[j0] as usize;
                let p0 = self.pos_in_run[j0] as i64;
                nbr_ids[slot] = t.agent_id[j0];
                classes[1 + slot] = t.class[j0];
                lanes[1 + slot] = t.lane_id[j0].map_or(MISSING_ID as f32, |l| l as f32);
                lengths[1 + slot] = t.length[j0] as f32;
                widths[1 + slot] = t.width[j0] as f32;
                self.finite(r0, j0, "lengths", &["length"], &lengths[1 + slot..2 + slot])?;
                self.finite(r0, j0, "widths", &["width"], &widths[1 + slot..2 + slot])?;
                for s in 0..h {
                    let back = (h - 1 - s) as i64;
                    if let Some(row) =
                        self.row_at(jrun, p0 - back * q as i64, f0 - back * self.window_step)
                    {
                        let at = &mut nbr_hist[(slot * h + s) * nf..(slot * h + s + 1) * nf];
                        self.features(row, &frame, at);
                        self.finite(r0, row, "nbr_hist", &STEP_FEATURES, at)?;
                        nbr_hist_mask[slot * h + s] = 1.0;
                    }
                }
                for (q, &step) in HORIZON_STEPS.iter().enumerate() {
                    let ahead = step as i64;
                    if let Some(row) =
                        self.row_at(jrun, p0 + ahead * q as i64, f0 + ahead * self.window_step)
                    {
                        let at = &mut nbr_end[(slot * e + q) * 4..(slot * e + q + 1) * 4];
                        self.state(row, &frame, at);
                        self.finite(r0, row, "nbr_end", &STATE, at)?;
                        nbr_end_mask[slot * e + q] = 1.0;
                    }
                }
            }
            keys.push(self.key(r0, nbrs.len()));
        }
        Ok(keys)
    }

    /// The key and labels of the window of ego row `r0` with `num_neighbours` filled slots.
    fn key(&self, r0: usize, num_neighbours: usize) -> Key {
        let t: &Table = &self.table;
        let rec = t.rec[r0] as usize;
        let ctca = self.risk.collision_tca_s[r0];
        Key {
            recording: rec,
            ego_id: t.agent_id[r0],
            t0_frame: t.frame[r0],
            t0_s: t.t[r0],
            road: t.road[r0],
            origin: (t.x[r0], t.y[r0]),
            heading: t.heading[r0],
            split: split_of(
                self.dataset,
                &t.recordings[rec],
                t.agent_id[r0],
                self.max_id[rec],
            ),
            c5: ctca.is_some_and(|c| c <= 5.0),
            c10: ctca.is_some_and(|c| c <= 10.0),
            num_neighbours: num_neighbours as i32,
        }
    }

    /// The `keys` layout of this file's windows (`rhp_schemas::features::windows_keys`): the
    /// key columns and `nbr_ids` of every window, without the tensors, one batch per
    /// [`BATCH_WINDOWS`] (built in parallel on the rayon pool).
    pub fn key_batches(&self) -> Result<Vec<RecordBatch>> {
        let n = self.config.neighbours;
        let schema = rhp_schemas::features::windows_keys_schema(n);
        let chunks: Vec<&[Candidate]> = self.candidates.chunks(BATCH_WINDOWS).collect();
        chunks
            .par_iter()
            .map(|cands| {
                let mut keys = Keys::with_capacity(cands.len());
                let mut ids = vec![MISSING_ID; cands.len() * n];
                for (w, cand) in cands.iter().enumerate() {
                    let r0 = self.order[self.runs[cand.run].clone()][cand.k] as usize;
                    let nbrs = self.neighbours(r0);
                    for (slot, &j) in nbrs.iter().enumerate() {
                        ids[w * n + slot] = self.table.agent_id[j];
                    }
                    keys.push(self.key(r0, nbrs.len()));
                }
                let cols = self.key_columns(&keys, &ids)?;
                RecordBatch::try_new(schema.clone(), cols).map_err(|source| {
                    Error::arrow(
                        format!("{}: windows keys batch", self.table.path.display()),
                        source,
                    )
                })
            })
            .collect()
    }

    /// The columns of the schema before the f32 tensors (keys, labels, `nbr_ids`), in order.
    fn key_columns(&self, keys: &Keys, nbr_ids: &[i64]) -> Result<Vec<ArrayRef>> {
        let t: &Table = &self.table;
        let m = keys.0.len();
        let n = self.config.neighbours;
        let ids_field = Arc::new(arrow::datatypes::Field::new("item", DataType::Int64, false));
        let nbr_ids: ArrayRef = Arc::new(
            FixedSizeListArray::try_new(
                ids_field,
                n as i32,
                Arc::new(Int64Array::from(nbr_ids.to_vec())),
                None,
            )
            .map_err(|source| Error::arrow("windows nbr_ids".into(), source))?,
        );
        let mut cols: Vec<ArrayRef> = Vec::with_capacity(15);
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
        Ok(cols)
    }

    fn batch(&self, cands: &[Candidate]) -> Result<RecordBatch> {
        let mut tensors = Tensors::default();
        let keys = self.fill(cands, None, &mut tensors)?;
        let cols = self.key_columns(&keys, &tensors.nbr_ids)?;
        self.with_tensors(cols, &tensors)
    }

    /// The windows anchored at `(recording index, ego id, t0 frame)` with the neighbours
    /// `(recording index, agent id)` at t0 given for each (at most N), as a batch of the
    /// windows schema whose key columns are `key_columns` (the rows' own, in schema order):
    /// the tensors of the windows a `keys` layout file names, built exactly as the stage
    /// builds them. Errors: a window or neighbour the table does not hold.
    pub fn assemble_batch(
        &self,
        key_columns: Vec<ArrayRef>,
        windows: &[(u32, i64, i64)],
        neighbours: &[Vec<i64>],
    ) -> Result<RecordBatch> {
        let t: &Table = &self.table;
        let missing = |what: String| Error::Input {
            path: t.path.clone(),
            message: what,
        };
        let run_of = |rec: u32, id: i64| -> Option<usize> {
            let p = self.runs.partition_point(|r| {
                let row = self.order[r.start] as usize;
                (t.rec[row], t.agent_id[row]) < (rec, id)
            });
            let row = self.order[self.runs.get(p)?.start] as usize;
            ((t.rec[row], t.agent_id[row]) == (rec, id)).then_some(p)
        };
        let (back, ahead) = ((HISTORY_STEPS - 1) * self.ratio, FUTURE_STEPS * self.ratio);
        let span = (HISTORY_STEPS - 1 + FUTURE_STEPS) as i64 * self.window_step;
        let mut cands = Vec::with_capacity(windows.len());
        let mut given = Vec::with_capacity(windows.len());
        for (w, &(rec, ego, f0)) in windows.iter().enumerate() {
            let at = |run: usize| {
                let rows = &self.order[self.runs[run].clone()];
                rows.binary_search_by_key(&f0, |&r| t.frame[r as usize])
                    .ok()
            };
            let run = run_of(rec, ego);
            let cand = run.and_then(|run| {
                let k = at(run)?;
                let rows = &self.order[self.runs[run].clone()];
                let complete = k >= back
                    && k + ahead < rows.len()
                    && t.frame[rows[k + ahead] as usize] - t.frame[rows[k - back] as usize] == span;
                complete.then_some(Candidate { run, k })
            });
            let cand = cand.ok_or_else(|| {
                missing(format!(
                    "window {w}: agent {ego} at frame {f0} has no complete window in this file"
                ))
            })?;
            let mut rows = Vec::with_capacity(neighbours[w].len());
            for &id in neighbours[w].iter().take(self.config.neighbours) {
                let row = run_of(rec, id).and_then(|run| {
                    at(run).map(|k| self.order[self.runs[run].clone()][k] as usize)
                });
                rows.push(row.ok_or_else(|| {
                    missing(format!(
                        "window {w}: neighbour {id} of agent {ego} is not in this file at frame {f0}"
                    ))
                })?);
            }
            cands.push(cand);
            given.push(rows);
        }
        let mut tensors = Tensors::default();
        self.fill(&cands, Some(&given), &mut tensors)?;
        self.with_tensors(key_columns, &tensors)
    }

    /// `cols` (the key columns) followed by the tensor columns of `tensors`, as a windows batch.
    fn with_tensors(&self, mut cols: Vec<ArrayRef>, tensors: &Tensors) -> Result<RecordBatch> {
        for (values, size) in tensors.columns(self.config.neighbours) {
            let field = Arc::new(arrow::datatypes::Field::new(
                "item",
                DataType::Float32,
                false,
            ));
            cols.push(
                FixedSizeListArray::try_new(
                    field,
                    size as i32,
                    Arc::new(Float32Array::from(values.to_vec())),
                    None,
                )
                .map(|a| Arc::new(a) as ArrayRef)
                .map_err(|source| Error::arrow("windows tensor column".into(), source))?,
            );
        }
        RecordBatch::try_new(self.schema.clone(), cols).map_err(|source| {
            Error::arrow(
                format!("{}: windows batch", self.table.path.display()),
                source,
            )
        })
    }
}

thread_local! {
    /// Each worker's tensor buffers, reused from batch to batch: a fresh zeroed 28 MB per
    /// batch cost page faults and a memset pass over cold memory.
    static SCRATCH: std::cell::Cell<Tensors> = std::cell::Cell::new(Tensors::default());
}

/// The tensor values of a batch of windows, row-major, one window after the other.
#[derive(Default)]
struct Tensors {
    ego_hist: Vec<f32>,
    nbr_hist: Vec<f32>,
    nbr_hist_mask: Vec<f32>,
    ego_future: Vec<f32>,
    nbr_end: Vec<f32>,
    nbr_end_mask: Vec<f32>,
    classes: Vec<f32>,
    lanes: Vec<f32>,
    lengths: Vec<f32>,
    widths: Vec<f32>,
    nbr_ids: Vec<i64>,
}

impl Tensors {
    /// Sizes every buffer for `m` windows of `n` neighbour slots (values left as they were).
    fn resize(&mut self, m: usize, n: usize) {
        let (h, fut, e, nf) = (
            HISTORY_STEPS,
            FUTURE_STEPS,
            HORIZON_STEPS.len(),
            STEP_FEATURES.len(),
        );
        self.ego_hist.resize(m * h * nf, 0.0);
        self.nbr_hist.resize(m * n * h * nf, 0.0);
        self.nbr_hist_mask.resize(m * n * h, 0.0);
        self.ego_future.resize(m * fut * 4, 0.0);
        self.nbr_end.resize(m * n * e * 4, 0.0);
        self.nbr_end_mask.resize(m * n * e, 0.0);
        for v in [
            &mut self.classes,
            &mut self.lanes,
            &mut self.lengths,
            &mut self.widths,
        ] {
            v.resize(m * (n + 1), 0.0);
        }
        self.nbr_ids.resize(m * n, MISSING_ID);
    }

    /// The f32 tensors in schema order, each with its list size.
    fn columns(&self, n: usize) -> [(&[f32], usize); 10] {
        let (h, fut, e, nf) = (
            HISTORY_STEPS,
            FUTURE_STEPS,
            HORIZON_STEPS.len(),
            STEP_FEATURES.len(),
        );
        [
            (&self.ego_hist[..], h * nf),
            (&self.nbr_hist[..], n * h * nf),
            (&self.nbr_hist_mask[..], n * h),
            (&self.ego_future[..], fut * 4),
            (&self.nbr_end[..], n * e * 4),
            (&self.nbr_end_mask[..], n * e),
            (&self.classes[..], n + 1),
            (&self.lanes[..], n + 1),
            (&self.lengths[..], n + 1),
            (&self.widths[..], n + 1),
        ]
    }
}

/// One encoded column chunk of a row group.
enum Chunk {
    /// From arrow-rs's column writer.
    Arrow(ArrowColumnChunk),
    /// From parquet's typed writer fed the values and levels directly: the bytes of the chunk
    /// (its pages, from offset 0) and its metadata.
    Direct(Vec<u8>, ColumnCloseResult),
}

/// Which columns of the windows schema are encoded directly, and the levels they share.
///
/// The f32 tensor columns are non-null fixed-size lists of non-null values, so every value has
/// the maximum definition level and a repetition level that only marks the start of each row;
/// handing the typed writer the values slice with those levels skips arrow-rs's per-value
/// level computation, index list and gather (most of the encoding time) and writes the same
/// pages.
struct EncodePlan {
    /// Per top-level field (one leaf each): the leaf's descriptor where it is encoded directly.
    direct: Vec<Option<ColumnDescPtr>>,
    props: WriterPropertiesPtr,
    /// Definition levels of a full batch of the widest tensor (all at the maximum).
    def: Vec<i16>,
    /// Repetition levels of a full batch per list size: 0 at each row start, else the maximum.
    rep: Vec<(usize, Vec<i16>)>,
}

impl EncodePlan {
    fn new(
        schema: &SchemaRef,
        leaves: &[ColumnDescPtr],
        props: WriterPropertiesPtr,
    ) -> Result<Self> {
        if leaves.len() != schema.fields().len() {
            return Err(Error::usage(format!(
                "windows schema: {} leaf columns for {} fields",
                leaves.len(),
                schema.fields().len()
            )));
        }
        let mut direct = Vec::with_capacity(leaves.len());
        let mut rep: Vec<(usize, Vec<i16>)> = Vec::new();
        let mut widest = 0;
        let mut max_def = 0;
        for (field, leaf) in schema.fields().iter().zip(leaves) {
            let tensor = match field.data_type() {
                DataType::FixedSizeList(item, size)
                    if !field.is_nullable()
                        && !item.is_nullable()
                        && item.data_type() == &DataType::Float32
                        && *size > 0
                        && leaf.physical_type() == FloatType::get_physical_type()
                        && leaf.max_rep_level() == 1 =>
                {
                    Some(*size as usize)
                }
                _ => None,
            };
            direct.push(tensor.map(|size| {
                widest = widest.max(size);
                max_def = leaf.max_def_level();
                if !rep.iter().any(|(s, _)| *s == size) {
                    let levels = (0..BATCH_WINDOWS * size)
                        .map(|i| if i % size == 0 { 0 } else { 1 })
                        .collect();
                    rep.push((size, levels));
                }
                leaf.clone()
            }));
        }
        Ok(EncodePlan {
            direct,
            props,
            def: vec![max_def; BATCH_WINDOWS * widest],
            rep,
        })
    }

    /// Encodes `values` (rows of `size` values) as the column chunk of `descr`.
    fn encode_f32(
        &self,
        descr: &ColumnDescPtr,
        values: &[f32],
        size: usize,
    ) -> parquet::errors::Result<(Vec<u8>, ColumnCloseResult)> {
        let n = values.len();
        let rep = self
            .rep
            .iter()
            .find(|(s, _)| *s == size)
            .map(|(_, r)| &r[..n])
            .ok_or_else(|| {
                parquet::errors::ParquetError::General(format!("no levels for lists of {size}"))
            })?;
        let mut sink = TrackedWrite::new(Vec::new());
        let close = {
            let pages = Box::new(SerializedPageWriter::new(&mut sink));
            let writer = get_column_writer(descr.clone(), self.props.clone(), pages);
            let mut typed = FloatType::get_column_writer(writer).ok_or_else(|| {
                parquet::errors::ParquetError::General(format!(
                    "{} is not a float column",
                    descr.path()
                ))
            })?;
            typed.write_batch(values, Some(&self.def[..n]), Some(rep))?;
            typed.close()?
        };
        Ok((sink.into_inner()?, close))
    }
}

/// The encoded bytes as parquet's in-memory chunk reader (`bytes::Bytes`), the type named
/// through the signature of `ByteArray::set_data` so this crate needs no direct dependency on
/// `bytes`.
fn in_memory<B: From<Vec<u8>>>(bytes: Vec<u8>, _type_of: fn(&mut ByteArray, B)) -> B {
    B::from(bytes)
}

fn parquet_error(path: &Path, source: parquet::errors::ParquetError) -> Error {
    Error::Store(rhp_schemas::Error::Parquet {
        path: path.to_path_buf(),
        source,
    })
}

/// Writer properties of a `windows` file with `neighbours` slots: zstd, a row group per batch,
/// the schema tag and `config_json` in the key-value metadata, and for the f32 tensor columns
/// plain encoding without dictionary or statistics (the fastest to write; with zstd smaller
/// than BYTE_STREAM_SPLIT here, 91 vs 113 MB on the same windows).
pub fn writer_properties(
    neighbours: usize,
    config_json: &str,
    zstd_level: i32,
) -> Result<WriterProperties> {
    let level = ZstdLevel::try_new(zstd_level)
        .map_err(|e| Error::usage(format!("zstd level {zstd_level}: {e}")))?;
    let schema = rhp_schemas::features::windows_schema(neighbours);
    let mut kv = vec![KeyValue::new(
        CONFIG_KEY.to_string(),
        config_json.to_string(),
    )];
    if let Some(tag) = schema.metadata().get(SCHEMA_KEY) {
        kv.push(KeyValue::new(SCHEMA_KEY.to_string(), tag.clone()));
    }
    let mut p = WriterProperties::builder()
        .set_compression(Compression::ZSTD(level))
        .set_max_row_group_row_count(Some(BATCH_WINDOWS))
        .set_key_value_metadata(Some(kv));
    for t in window_tensors(neighbours) {
        let path = ColumnPath::from(vec![t.name.to_string(), "list".into(), "item".into()]);
        p = p
            .set_column_dictionary_enabled(path.clone(), false)
            .set_column_encoding(path.clone(), Encoding::PLAIN)
            .set_column_statistics_enabled(path, EnabledStatistics::None);
    }
    Ok(p.build())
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
