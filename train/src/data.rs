//! Streaming the windows files (either layout: `windows`, or `windows_keys` whose tensors are
//! assembled from the risk files as they are read, `rhp_windows::assemble`) into batches.
//!
//! An epoch visits every row group of every file once, in an order drawn from the seed and the
//! epoch (file-major where keys files are read: see [`WindowFiles::stream`]). A background thread reads the row groups in that order (arrow-rs, only the columns
//! the model needs), keeps the rows of the wanted split and hands them over through a bounded
//! channel; the main thread draws windows at random from a shuffle buffer of bounded size and
//! copies their contiguous `f32` slices into batch buffers, which become tensors in one
//! `TensorData` each. Memory is bounded by the buffer, the channel and one row group, whatever
//! the dataset's size. The stream is a pure function of (files, split, seed, epoch), so a
//! resumed run skips the batches it already trained on and continues exactly.
use crate::error::{Error, Result};
use arrow::array::{Array, AsArray, RecordBatch};
use arrow::datatypes::{Float32Type, Float64Type};
use rand::seq::SliceRandom;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rhp_model::Batch;
use rhp_schemas::enums::WindowsLayout;
use rhp_schemas::features::{FUTURE_STEPS, HISTORY_STEPS, HORIZON_INDEX, HORIZONS};
use rhp_schemas::features::{STATE_FEATURES, STEP_FEATURES};
use rhp_windows::assemble::{Assembler, WindowsFile};
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;

use burn::prelude::*;
use rhp_model::authors::AuthorsDataset;
use rhp_model::authors::batch::AuthorsBatch;
use rhp_model::authors::inputs::{TrackSource, TrainingWindow, training_window};

/// Columns the loader reads (what [`Chunk::from_batch`] needs of a windows batch).
pub const LOADER_COLUMNS: [&str; 8] = [
    "split",
    "widths",
    "ego_hist",
    "nbr_hist",
    "nbr_hist_mask",
    "ego_future",
    "nbr_endpoints",
    "nbr_endpoints_mask",
];

/// The `windows` files of a training run and their row groups.
#[derive(Debug, Clone)]
pub struct WindowFiles {
    /// The files, sorted by path.
    pub files: Vec<PathBuf>,
    /// (file index, row group index, rows) of every row group.
    pub row_groups: Vec<(usize, usize, usize)>,
    /// Neighbour slots N (the same in every file).
    pub neighbours: usize,
    /// Per-step features F.
    pub features: usize,
    /// Each file opened once: its layout and footer (a row group's reader starts from it).
    opened: Arc<Vec<WindowsFile>>,
    /// Decode threads of a stream (0: [`default_readers`]).
    pub readers: usize,
    /// Build the authors' network's inputs and targets of every window too
    /// ([`WindowFiles::with_authors`]).
    pub authors: Option<AuthorsSource>,
}

/// Where the authors' inputs of the windows come from: the store's `tracks` (their features
/// and neighbour slots are not in `windows`), in their configuration `dataset`.
#[derive(Debug, Clone, PartialEq)]
pub struct AuthorsSource {
    /// The store folder.
    pub store: PathBuf,
    /// The configuration (agent rows, slots, units) the inputs are built for.
    pub dataset: AuthorsDataset,
}

/// The window-key columns the authors' inputs are built from.
const AUTHORS_KEY_COLUMNS: [&str; 4] = ["dataset", "recording", "ego_id", "t0_frame"];

/// One reader thread's tracks: the file and the recording it read last (a windows file's row
/// groups are of one tracks file, so a reader reads a file only when its file changes).
type TrackCache = Option<TrackSource>;

/// Decode threads of a stream by default: one per core, at most 4 (beyond that, copying the
/// windows into batches on the consuming thread is the limit).
pub fn default_readers() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get().clamp(1, 4))
}

/// The decode threads a stream of [`WindowFiles::readers`] `readers` runs.
pub fn readers_for(readers: usize) -> usize {
    if readers == 0 {
        default_readers()
    } else {
        readers
    }
}

impl WindowFiles {
    /// Finds `store/windows/<dataset>/*.parquet` for each dataset and checks every file's
    /// schema (the `windows` artifact, the same N everywhere, x, y, vx, vy first).
    pub fn discover(store: &Path, datasets: &[String]) -> Result<Self> {
        let mut files = Vec::new();
        let store = rhp_schemas::store::Store::new(store);
        store.require()?;
        // Names are checked by the schemas crate, as in every stage (an unknown name is not a
        // missing windows folder).
        for ds in rhp_schemas::enums::Dataset::parse_names(datasets)? {
            let dir = store.windows_dir(&ds);
            let mut found: Vec<PathBuf> = match std::fs::read_dir(&dir) {
                Ok(entries) => entries
                    .filter_map(|e| e.ok().map(|e| e.path()))
                    .filter(|p| p.extension().is_some_and(|x| x == "parquet"))
                    .collect(),
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => Vec::new(),
                Err(e) => return Err(Error::io(dir, e)),
            };
            if found.is_empty() {
                return Err(store.no_windows(&ds).into());
            }
            found.sort();
            files.extend(found);
        }
        Self::open(files)
    }

    /// Opens the given files (checked like [`discover`](Self::discover)), of either layout:
    /// dense `windows` files, or `windows_keys` files whose tensors are assembled from the
    /// store's `risk` files as they are read (`rhp_windows::assemble`).
    pub fn open(files: Vec<PathBuf>) -> Result<Self> {
        let mut row_groups = Vec::new();
        let mut neighbours = None;
        let mut opened = Vec::with_capacity(files.len());
        for (k, path) in files.iter().enumerate() {
            let file = WindowsFile::open(path).map_err(windows_error)?;
            let n = file.neighbours;
            match neighbours {
                None => neighbours = Some(n),
                Some(m) if m != n => {
                    return Err(Error::Input(format!(
                        "{}: {n} neighbour slots, but earlier files have {m}",
                        path.display()
                    )));
                }
                _ => {}
            }
            // A keys file's tensors come from this build's own filling code; a dense file's
            // were written by some build, whose feature order is checked.
            if file.layout == WindowsLayout::Dense {
                check_features(path, file.metadata().schema())?;
            }
            for (g, rows) in file.row_group_rows().into_iter().enumerate() {
                row_groups.push((k, g, rows));
            }
            opened.push(file);
        }
        Ok(Self {
            files,
            row_groups,
            neighbours: neighbours.ok_or_else(|| Error::Input("no windows files".into()))?,
            features: STEP_FEATURES.len(),
            opened: Arc::new(opened),
            readers: 0,
            authors: None,
        })
    }

    /// Whether any file is of the keys layout (its tensors assembled when read).
    pub fn has_keys(&self) -> bool {
        self.opened.iter().any(|f| f.layout == WindowsLayout::Keys)
    }

    /// The order an epoch reads the row groups in, as (file, row group). Unshuffled: file
    /// order. Shuffled dense files: every row group anywhere. With keys files, file-major:
    /// the files shuffled, then each file's row groups, so that a file's risk rows are read
    /// and indexed once per epoch (the shuffle buffer then mixes the windows).
    fn epoch_order(&self, shuffle: bool, rng: &mut ChaCha8Rng) -> Vec<(usize, usize)> {
        let mut order: Vec<(usize, usize)> =
            self.row_groups.iter().map(|(k, g, _)| (*k, *g)).collect();
        if !shuffle {
            return order;
        }
        if !self.has_keys() {
            order.shuffle(rng);
            return order;
        }
        let mut files: Vec<usize> = (0..self.files.len()).collect();
        files.shuffle(rng);
        let mut by_file = Vec::with_capacity(order.len());
        for k in files {
            let mut groups: Vec<(usize, usize)> =
                order.iter().filter(|(f, _)| *f == k).copied().collect();
            groups.shuffle(rng);
            by_file.extend(groups);
        }
        by_file
    }

    /// The same files, each batch also carrying the authors' network's inputs and targets of
    /// its windows ([`Batch::authors`]), built from the store's `tracks` in `dataset`'s
    /// configuration.
    pub fn with_authors(mut self, store: &Path, dataset: AuthorsDataset) -> Self {
        self.authors = Some(AuthorsSource {
            store: store.to_path_buf(),
            dataset,
        });
        self
    }

    /// The same files streamed with `readers` decode threads (0: [`default_readers`]).
    pub fn with_readers(mut self, readers: usize) -> Self {
        self.readers = readers;
        self
    }

    /// Total rows over all files (every split).
    pub fn rows(&self) -> usize {
        self.row_groups.iter().map(|r| r.2).sum()
    }

    /// Rows of `split` over all files (reads the `split` column only).
    pub fn split_rows(&self, split: &str) -> Result<usize> {
        let mut n = 0;
        for (k, path) in self.files.iter().enumerate() {
            for batch in self.read_columns(k, &["split"], 64 * 1024, None)? {
                let batch = batch?;
                let splits = batch
                    .column(0)
                    .as_string_opt::<i32>()
                    .ok_or_else(|| Error::Read {
                        path: path.clone(),
                        message: "column `split` is not a string column".into(),
                    })?;
                n += splits.iter().filter(|s| *s == Some(split)).count();
            }
        }
        Ok(n)
    }
}

fn check_features(path: &Path, schema: &arrow::datatypes::Schema) -> Result<()> {
    let want = STEP_FEATURES.join(",");
    for name in ["ego_hist", "nbr_hist"] {
        let f = schema.field_with_name(name).map_err(|e| Error::Read {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        if let Some(got) = f.metadata().get(rhp_schemas::features::FEATURES_KEY)
            && *got != want
        {
            return Err(Error::Read {
                path: path.to_path_buf(),
                message: format!("column `{name}` has features `{got}`, expected `{want}`"),
            });
        }
    }
    debug_assert_eq!(&STEP_FEATURES[..4], &STATE_FEATURES[..]);
    Ok(())
}

/// The windows of one split read from one row group: contiguous `f32` columns.
#[derive(Debug, Default)]
pub struct Chunk {
    /// Rows.
    pub rows: usize,
    ego_hist: Vec<f32>,
    nbr_hist: Vec<f32>,
    nbr_hist_mask: Vec<f32>,
    ego_future: Vec<f32>,
    nbr_endpoints: Vec<f32>,
    nbr_endpoints_mask: Vec<f32>,
    widths: Vec<f32>,
    /// The authors' inputs and targets of each row (streams with an [`AuthorsSource`]).
    authors: Vec<TrainingWindow>,
}

impl WindowFiles {
    /// A reader of the named `columns` of file `k` (opened once, by [`open`](Self::open)), all
    /// its row groups, `batch_size` rows per batch; errors name the file and the missing
    /// column. With `only_split`, a keys file assembles the rows of that split only
    /// ([`rhp_windows::assemble::WindowsReader::only_split`]; the caller still filters by split).
    pub fn read_columns(
        &self,
        k: usize,
        columns: &[&str],
        batch_size: usize,
        only_split: Option<&str>,
    ) -> Result<impl Iterator<Item = Result<RecordBatch>> + use<>> {
        let mut reader = self.opened[k]
            .read(columns, None, batch_size, None)
            .map_err(windows_error)?;
        if let Some(split) = only_split {
            reader = reader.only_split(split);
        }
        Ok(reader.map(|b| b.map_err(windows_error)))
    }
}

/// The training stage's error of an error reading windows: a file's bad input stays the
/// file's ([`Error::Read`]), the store's stays the store's.
pub fn windows_error(e: rhp_windows::Error) -> Error {
    match e {
        rhp_windows::Error::Store(s) => Error::Store(s),
        rhp_windows::Error::Input { path, message } => Error::Read { path, message },
        other => Error::Input(other.to_string()),
    }
}

/// The assemblers of the keys files a stream's readers are on, shared by its reader threads:
/// in file-major order they read one file's row groups at the same time, so each risk file is
/// read and indexed once per epoch; at most `capacity` are held (one per reader, and one).
struct Assemblers {
    held: std::sync::Mutex<VecDeque<(usize, Arc<Assembler>)>>,
    capacity: usize,
}

impl Assemblers {
    fn new(capacity: usize) -> Self {
        Assemblers {
            held: std::sync::Mutex::new(VecDeque::new()),
            capacity: capacity.max(1),
        }
    }

    /// The assembler of file `k` (`file`), `None` for a dense file.
    fn of(&self, k: usize, file: &WindowsFile) -> Result<Option<Arc<Assembler>>> {
        if file.layout == WindowsLayout::Dense {
            return Ok(None);
        }
        // Built under the lock: a reader that wants the same file waits rather than reading
        // it a second time.
        let mut held = self.held.lock().map_err(|_| {
            Error::Internal("a reader thread failed while opening a risk file".into())
        })?;
        if let Some((_, a)) = held.iter().find(|(f, _)| *f == k) {
            return Ok(Some(a.clone()));
        }
        let Some(a) = file.assembler().map_err(windows_error)?.map(Arc::new) else {
            return Ok(None);
        };
        held.push_back((k, a.clone()));
        if held.len() > self.capacity {
            held.pop_front();
        }
        Ok(Some(a))
    }
}

/// Rows decoded at a time from a row group: one [`Chunk`] each. Small enough that every buffer
/// of a piece (about 10 MB at N = 30) is below glibc's largest mmap threshold, so that with
/// [`crate::allocator::keep_freed_memory`] the decoder's and the chunk's buffers are reused
/// from the heap rather than mapped, faulted in and unmapped for every row group (at N = 30 a
/// 2048-row group decodes to about 90 MB).
pub const READ_PIECE_ROWS: usize = 256;

/// The rows of `split` in one row group of a file whose footer is `meta`, in pieces of at most
/// [`READ_PIECE_ROWS`] decoded rows, in file order. A panic of the
/// Parquet decoder on corrupt data (parquet 60.2 panics on negative column offsets in a footer;
/// found by the windows fuzz driver) is an error naming the file, not a dead prefetch thread.
fn read_chunk(
    file: &WindowsFile,
    assembler: Option<Arc<Assembler>>,
    row_group: usize,
    split: &str,
    n: usize,
    authors: Option<(&AuthorsSource, &mut TrackCache)>,
) -> Result<Vec<Chunk>> {
    let chunks = rhp_schemas::runtime::parquet_io::guard_decode(&file.path, || {
        read_chunk_unguarded(file, assembler, row_group, split, n, authors.is_some())
    })?;
    match authors {
        Some((source, cache)) => chunks
            .into_iter()
            .map(|(chunk, keys)| with_authors_windows(chunk, &keys, source, cache))
            .collect(),
        None => Ok(chunks.into_iter().map(|(c, _)| c).collect()),
    }
}

/// The key of a window the authors' inputs are built for: (dataset, recording, ego, t0 frame).
type AnchorKey = (String, String, i64, i64);

/// The keys and headings of a piece's rows, in row order.
type RowKeys = Vec<(AnchorKey, f64)>;

/// `chunk` with the authors' inputs and targets of its rows (`keys`, in row order).
fn with_authors_windows(
    mut chunk: Chunk,
    keys: &[(AnchorKey, f64)],
    source: &AuthorsSource,
    cache: &mut TrackCache,
) -> Result<Chunk> {
    chunk.authors.reserve(keys.len());
    for ((dataset, recording, ego, t0), heading) in keys {
        let idx = cache
            .get_or_insert_with(|| TrackSource::new(&source.store))
            .index(dataset, recording)?;
        let window = training_window(source.dataset, idx, *ego, *t0, *heading)?.ok_or_else(|| {
            Error::Input(format!(
                "{dataset}/{recording} ego {ego} t0 frame {t0}: the ego's 16 history steps are not in tracks"
            ))
        })?;
        chunk.authors.push(window);
    }
    Ok(chunk)
}

/// The keys and headings of the rows of `split` in `batch`, in row order.
fn split_keys(batch: &RecordBatch, split: &str) -> std::result::Result<RowKeys, String> {
    let text = |name: &str| {
        batch
            .column_by_name(name)
            .and_then(|c| c.as_string_opt::<i32>())
            .ok_or_else(|| format!("no Utf8 column `{name}`"))
    };
    let int = |name: &str| {
        batch
            .column_by_name(name)
            .and_then(|c| c.as_primitive_opt::<arrow::datatypes::Int64Type>())
            .ok_or_else(|| format!("no Int64 column `{name}`"))
    };
    let (splits, datasets, recordings) = (text("split")?, text("dataset")?, text("recording")?);
    let (egos, t0s) = (int("ego_id")?, int("t0_frame")?);
    let headings = batch
        .column_by_name("heading")
        .and_then(|c| c.as_primitive_opt::<Float64Type>())
        .ok_or("no Float64 column `heading`")?;
    Ok((0..batch.num_rows())
        .filter(|r| splits.value(*r) == split)
        .map(|r| {
            (
                (
                    datasets.value(r).to_string(),
                    recordings.value(r).to_string(),
                    egos.value(r),
                    t0s.value(r),
                ),
                headings.value(r),
            )
        })
        .collect())
}

/// The pieces of `split` of one row group, each with its rows' keys when `keys` is asked for.
fn read_chunk_unguarded(
    file: &WindowsFile,
    assembler: Option<Arc<Assembler>>,
    row_group: usize,
    split: &str,
    n: usize,
    keys: bool,
) -> Result<Vec<(Chunk, RowKeys)>> {
    let read_err = |e: String| Error::Read {
        path: file.path.clone(),
        message: e,
    };
    let mut columns = LOADER_COLUMNS.to_vec();
    if keys {
        columns.extend(AUTHORS_KEY_COLUMNS);
        columns.push("heading");
    }
    let reader = file
        .read(&columns, Some(vec![row_group]), READ_PIECE_ROWS, assembler)
        .map_err(windows_error)?
        .only_split(split);
    let f = STEP_FEATURES.len();
    let mut pieces = Vec::new();
    for batch in reader {
        let batch = batch.map_err(windows_error)?;
        let mut chunk = Chunk::default();
        append(&mut chunk, &batch, split, n, f).map_err(read_err)?;
        let row_keys = if keys {
            split_keys(&batch, split).map_err(read_err)?
        } else {
            Vec::new()
        };
        if chunk.rows > 0 {
            pieces.push((chunk, row_keys));
        }
    }
    Ok(pieces)
}

impl Chunk {
    /// The rows of `split` in a `windows` record batch (which holds at least the loader's
    /// columns), in batch order: the evaluation stage reads the window keys from the same
    /// batch and pairs them with these rows.
    pub fn from_batch(
        batch: &RecordBatch,
        split: &str,
        n: usize,
    ) -> std::result::Result<Self, String> {
        let mut chunk = Chunk::default();
        append(&mut chunk, batch, split, n, STEP_FEATURES.len())?;
        Ok(chunk)
    }

    /// Ego history of row `r` [16, F] (agent-centric frame, raw features).
    pub fn ego_hist(&self, r: usize) -> &[f32] {
        let size = HISTORY_STEPS * STEP_FEATURES.len();
        &self.ego_hist[r * size..(r + 1) * size]
    }

    /// Neighbour histories of row `r` [N, 16, F] (zeros where missing).
    pub fn nbr_hist(&self, r: usize, n: usize) -> &[f32] {
        let size = n * HISTORY_STEPS * STEP_FEATURES.len();
        &self.nbr_hist[r * size..(r + 1) * size]
    }

    /// Presence of the neighbours of row `r` at each history step [N, 16] (1 or 0).
    pub fn nbr_hist_mask(&self, r: usize, n: usize) -> &[f32] {
        &self.nbr_hist_mask[r * n * HISTORY_STEPS..(r + 1) * n * HISTORY_STEPS]
    }

    /// Ego future of row `r` [25, 4] (x, y, vx, vy; agent-centric frame).
    pub fn ego_future(&self, r: usize) -> &[f32] {
        &self.ego_future[r * FUTURE_STEPS * 4..(r + 1) * FUTURE_STEPS * 4]
    }
}

fn append(
    chunk: &mut Chunk,
    batch: &RecordBatch,
    split: &str,
    n: usize,
    f: usize,
) -> std::result::Result<(), String> {
    let splits = batch
        .column_by_name("split")
        .ok_or("no split column")?
        .as_string_opt::<i32>()
        .ok_or("split is not Utf8")?;
    let keep: Vec<usize> = (0..batch.num_rows())
        .filter(|r| splits.value(*r) == split)
        .collect();
    let sizes = [
        ("ego_hist", HISTORY_STEPS * f),
        ("nbr_hist", n * HISTORY_STEPS * f),
        ("nbr_hist_mask", n * HISTORY_STEPS),
        ("ego_future", FUTURE_STEPS * 4),
        ("nbr_endpoints", n * HORIZONS * 4),
        ("nbr_endpoints_mask", n * HORIZONS),
        ("widths", n + 1),
    ];
    let mut outs = [
        &mut chunk.ego_hist,
        &mut chunk.nbr_hist,
        &mut chunk.nbr_hist_mask,
        &mut chunk.ego_future,
        &mut chunk.nbr_endpoints,
        &mut chunk.nbr_endpoints_mask,
        &mut chunk.widths,
    ];
    for ((name, size), out) in sizes.iter().zip(outs.iter_mut()) {
        let col = batch
            .column_by_name(name)
            .ok_or_else(|| format!("no column `{name}`"))?
            .as_fixed_size_list_opt()
            .ok_or_else(|| format!("`{name}` is not a fixed-size list"))?;
        if col.value_length() as usize != *size {
            return Err(format!(
                "`{name}` holds {} values per row, expected {size}",
                col.value_length()
            ));
        }
        let values = col
            .values()
            .as_primitive_opt::<Float32Type>()
            .ok_or_else(|| format!("`{name}` is not a list of f32"))?
            .values();
        out.reserve(keep.len() * size);
        for r in &keep {
            let start = col.value_offset_at(*r);
            out.extend_from_slice(&values[start..start + size]);
        }
        if col.null_count() > 0 {
            return Err(format!("`{name}` has null rows"));
        }
    }
    chunk.rows += keep.len();
    Ok(())
}

/// Host-side batch buffers, filled by copying whole per-window slices.
#[derive(Debug, Default)]
pub struct HostBatch {
    /// Windows in the batch.
    pub rows: usize,
    hist: Vec<f32>,
    nbr_hist_mask: Vec<f32>,
    ego_future: Vec<f32>,
    nbr_endpoints: Vec<f32>,
    nbr_endpoints_mask: Vec<f32>,
    /// The authors' inputs and targets of the windows (streams with an [`AuthorsSource`]).
    authors: Vec<TrainingWindow>,
    /// Their configuration (with `authors`).
    authors_dataset: Option<AuthorsDataset>,
}

impl HostBatch {
    fn push(&mut self, c: &Chunk, r: usize, n: usize, f: usize) {
        if let Some(w) = c.authors.get(r) {
            self.authors.push(w.clone());
        }
        // Ego first, then the neighbours: [A, 16, F] per window.
        self.hist
            .extend_from_slice(&c.ego_hist[r * HISTORY_STEPS * f..(r + 1) * HISTORY_STEPS * f]);
        self.hist.extend_from_slice(
            &c.nbr_hist[r * n * HISTORY_STEPS * f..(r + 1) * n * HISTORY_STEPS * f],
        );
        self.nbr_hist_mask.extend_from_slice(
            &c.nbr_hist_mask[r * n * HISTORY_STEPS..(r + 1) * n * HISTORY_STEPS],
        );
        self.ego_future
            .extend_from_slice(&c.ego_future[r * FUTURE_STEPS * 4..(r + 1) * FUTURE_STEPS * 4]);
        self.nbr_endpoints
            .extend_from_slice(&c.nbr_endpoints[r * n * HORIZONS * 4..(r + 1) * n * HORIZONS * 4]);
        self.nbr_endpoints_mask
            .extend_from_slice(&c.nbr_endpoints_mask[r * n * HORIZONS..(r + 1) * n * HORIZONS]);
        self.rows += 1;
    }

    /// The rows `rows` of `chunk` as one batch, in order (`n` neighbour slots).
    pub fn from_chunk(chunk: &Chunk, rows: std::ops::Range<usize>, n: usize) -> Self {
        let mut out = Self::default();
        for r in rows {
            out.push(chunk, r, n, STEP_FEATURES.len());
        }
        out
    }

    /// Splits the batch into at most `parts` batches of consecutive windows, sizes differing
    /// by at most one (the first ones larger), none empty: the shards of a data-parallel step.
    pub fn split(self, parts: usize) -> Vec<HostBatch> {
        let parts = parts.clamp(1, self.rows.max(1));
        if parts == 1 {
            return vec![self];
        }
        let rows = self.rows;
        let (base, extra) = (rows / parts, rows % parts);
        let sizes: Vec<usize> = (0..parts).map(|i| base + usize::from(i < extra)).collect();
        // The windows of `v` (equal-sized rows) in consecutive runs of `sizes`.
        let cut = |v: Vec<f32>| -> Vec<Vec<f32>> {
            let per = v.len() / rows;
            let mut start = 0;
            sizes
                .iter()
                .map(|r| {
                    let part = v[start..start + r * per].to_vec();
                    start += r * per;
                    part
                })
                .collect()
        };
        let mut hist = cut(self.hist).into_iter();
        let mut nbr_hist_mask = cut(self.nbr_hist_mask).into_iter();
        let mut ego_future = cut(self.ego_future).into_iter();
        let mut nbr_endpoints = cut(self.nbr_endpoints).into_iter();
        let mut nbr_endpoints_mask = cut(self.nbr_endpoints_mask).into_iter();
        let mut authors = self.authors.into_iter();
        let authors_dataset = self.authors_dataset;
        sizes
            .iter()
            .map(|r| HostBatch {
                authors: authors.by_ref().take(*r).collect(),
                authors_dataset,
                rows: *r,
                hist: hist.next().unwrap_or_default(),
                nbr_hist_mask: nbr_hist_mask.next().unwrap_or_default(),
                ego_future: ego_future.next().unwrap_or_default(),
                nbr_endpoints: nbr_endpoints.next().unwrap_or_default(),
                nbr_endpoints_mask: nbr_endpoints_mask.next().unwrap_or_default(),
            })
            .collect()
    }

    /// Moves the buffers to `device` as a [`Batch`] (raw features; the model normalises).
    /// Every tensor is assembled here and uploaded once (no concatenation, slicing or
    /// gathering on the device).
    pub fn into_batch(self, n: usize, f: usize, device: &Device) -> Batch {
        let b = self.rows;
        let a = n + 1;
        let mut hist_valid = Vec::with_capacity(b * a * HISTORY_STEPS);
        let mut last_state = Vec::with_capacity(b * a * 4);
        let mut endpoints = Vec::with_capacity(b * a * HORIZONS * 4);
        let mut endpoints_valid = Vec::with_capacity(b * a * HORIZONS);
        let present = |m: &f32| *m > 0.5;
        for r in 0..b {
            // The ego is present at every step and has every endpoint; the neighbours' masks.
            hist_valid.extend(std::iter::repeat_n(true, HISTORY_STEPS));
            hist_valid.extend(
                self.nbr_hist_mask[r * n * HISTORY_STEPS..(r + 1) * n * HISTORY_STEPS]
                    .iter()
                    .map(present),
            );
            for k in 0..a {
                let t0 = ((r * a + k) * HISTORY_STEPS + HISTORY_STEPS - 1) * f;
                last_state.extend_from_slice(&self.hist[t0..t0 + 4]);
            }
            for h in HORIZON_INDEX {
                let at = (r * FUTURE_STEPS + h) * 4;
                endpoints.extend_from_slice(&self.ego_future[at..at + 4]);
            }
            endpoints.extend_from_slice(
                &self.nbr_endpoints[r * n * HORIZONS * 4..(r + 1) * n * HORIZONS * 4],
            );
            endpoints_valid.extend(std::iter::repeat_n(true, HORIZONS));
            endpoints_valid.extend(
                self.nbr_endpoints_mask[r * n * HORIZONS..(r + 1) * n * HORIZONS]
                    .iter()
                    .map(present),
            );
        }
        let authors = match self.authors_dataset {
            Some(ds) if self.authors.len() == b => {
                let windows: Vec<&TrainingWindow> = self.authors.iter().collect();
                Some(AuthorsBatch::new(ds, &windows, device))
            }
            _ => None,
        };
        Batch {
            authors,
            hist: Tensor::from_data(TensorData::new(self.hist, [b, a, HISTORY_STEPS, f]), device),
            hist_valid: Tensor::from_data(
                TensorData::new(hist_valid, [b, a, HISTORY_STEPS]),
                device,
            ),
            last_state: Tensor::from_data(TensorData::new(last_state, [b, a, 4]), device),
            ego_future: Tensor::from_data(
                TensorData::new(self.ego_future, [b, FUTURE_STEPS, 4]),
                device,
            ),
            endpoints: Tensor::from_data(TensorData::new(endpoints, [b, a, HORIZONS, 4]), device),
            endpoints_valid: Tensor::from_data(
                TensorData::new(endpoints_valid, [b, a, HORIZONS]),
                device,
            ),
        }
    }
}

/// Options of an epoch stream.
#[derive(Debug, Clone)]
pub struct StreamOptions {
    /// Split to read (`train`, `val`, `test`).
    pub split: String,
    /// Windows per batch.
    pub batch: usize,
    /// Shuffle-buffer capacity in windows (0 or 1: no shuffling, file order).
    pub shuffle_buffer: usize,
    /// Seed of the run.
    pub seed: u64,
    /// Epoch (the order depends on it).
    pub epoch: usize,
    /// Row groups read ahead by the background thread.
    pub prefetch: usize,
    /// Whether to shuffle the row-group order and the windows (training) or keep file order.
    pub shuffle: bool,
    /// Whether to emit a final batch smaller than `batch`.
    pub keep_last: bool,
}

/// One epoch's batches, read by a background thread.
pub struct EpochStream {
    /// One channel per reader thread, taken round-robin from `next_reader`: one message per
    /// row group (its pieces, in order).
    rx: Vec<Receiver<Result<Vec<Arc<Chunk>>>>>,
    next_reader: usize,
    handles: Vec<JoinHandle<()>>,
    buffer: Vec<(Arc<Chunk>, usize)>,
    /// Pieces received and not yet all in the buffer, with the next row of the first.
    pending: VecDeque<(Arc<Chunk>, usize)>,
    rng: ChaCha8Rng,
    opts: StreamOptions,
    n: usize,
    f: usize,
    /// The authors' configuration the batches carry inputs for.
    authors: Option<AuthorsDataset>,
    done: bool,
}

impl WindowFiles {
    /// Starts streaming one epoch, the row groups in the order of `epoch_order` (every row group
    /// anywhere for dense files; file-major with keys files, so that each risk file is read and
    /// indexed once per epoch).
    pub fn stream(&self, opts: StreamOptions) -> EpochStream {
        let mut rng = ChaCha8Rng::seed_from_u64(
            opts.seed ^ (opts.epoch as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
        );
        let order = self.epoch_order(opts.shuffle, &mut rng);
        // Reader w decodes the row groups w, w + k, w + 2k, ... of the order into its own
        // bounded channel; the stream takes them round-robin, so the chunks arrive in the
        // order's sequence whatever the thread count.
        let k = readers_for(self.readers).min(order.len()).max(1);
        let depth = opts.prefetch.max(1).div_ceil(k);
        let n = self.neighbours;
        let mut rx = Vec::with_capacity(k);
        let mut handles = Vec::with_capacity(k);
        let assemblers = Arc::new(Assemblers::new(k + 1));
        for w in 0..k {
            let (tx, r): (SyncSender<Result<Vec<Arc<Chunk>>>>, _) = sync_channel(depth);
            let mine: Vec<(usize, usize)> = order.iter().skip(w).step_by(k).copied().collect();
            let split = opts.split.clone();
            let authors = self.authors.clone();
            let (opened, assemblers) = (self.opened.clone(), assemblers.clone());
            handles.push(std::thread::spawn(move || {
                let mut cache: TrackCache = None;
                for (file, g) in mine {
                    let chunk = assemblers
                        .of(file, &opened[file])
                        .and_then(|assembler| {
                            read_chunk(
                                &opened[file],
                                assembler,
                                g,
                                &split,
                                n,
                                authors.as_ref().map(|a| (a, &mut cache)),
                            )
                        })
                        .map(|pieces| pieces.into_iter().map(Arc::new).collect());
                    let failed = chunk.is_err();
                    if tx.send(chunk).is_err() || failed {
                        return;
                    }
                }
            }));
            rx.push(r);
        }
        EpochStream {
            rx,
            next_reader: 0,
            handles,
            buffer: Vec::new(),
            pending: VecDeque::new(),
            rng,
            opts,
            n,
            f: self.features,
            authors: self.authors.as_ref().map(|a| a.dataset),
            done: false,
        }
    }
}

impl EpochStream {
    /// Fills the shuffle buffer from the readers (sets `done` when they are exhausted).
    fn refill(&mut self) -> Result<()> {
        let cap = self.opts.shuffle_buffer.max(1);
        while self.buffer.len() < cap && !self.done {
            if let Some((chunk, next)) = self.pending.pop_front() {
                let take = (cap - self.buffer.len()).min(chunk.rows - next);
                self.buffer
                    .extend((next..next + take).map(|r| (chunk.clone(), r)));
                if next + take < chunk.rows {
                    self.pending.push_front((chunk, next + take));
                }
                continue;
            }
            // A closed channel at its turn: that reader has sent all its row groups, and
            // every earlier one has been taken, so the epoch's row groups are all read.
            let k = self.next_reader % self.rx.len();
            match self.rx[k].recv() {
                Ok(Ok(pieces)) => {
                    self.next_reader += 1;
                    self.pending.extend(pieces.into_iter().map(|c| (c, 0)));
                }
                Ok(Err(e)) => return Err(e),
                Err(_) => self.done = true,
            }
        }
        Ok(())
    }

    /// The next batch on the host, or `None` at the end of the epoch.
    pub fn next_host(&mut self) -> Result<Option<HostBatch>> {
        let mut out = HostBatch {
            authors_dataset: self.authors,
            ..HostBatch::default()
        };
        while out.rows < self.opts.batch {
            self.refill()?;
            if self.buffer.is_empty() {
                break;
            }
            let k = if self.opts.shuffle {
                self.rng.random_range(0..self.buffer.len())
            } else {
                0
            };
            let (chunk, r) = if self.opts.shuffle {
                self.buffer.swap_remove(k)
            } else {
                self.buffer.remove(0)
            };
            out.push(&chunk, r, self.n, self.f);
        }
        if out.rows == 0 || (out.rows < self.opts.batch && !self.opts.keep_last) {
            return Ok(None);
        }
        Ok(Some(out))
    }

    /// The next batch on `device`.
    pub fn next_batch(&mut self, device: &Device) -> Result<Option<Batch>> {
        Ok(self
            .next_host()?
            .map(|h| h.into_batch(self.n, self.f, device)))
    }

    /// The next batch split into one shard per device (consecutive windows, see
    /// [`HostBatch::split`]), each moved to its device; fewer shards than devices when the
    /// batch has fewer windows. With one device, [`next_batch`](Self::next_batch).
    pub fn next_shards(&mut self, devices: &[Device]) -> Result<Option<Vec<Batch>>> {
        let Some(host) = self.next_host()? else {
            return Ok(None);
        };
        let (n, f) = (self.n, self.f);
        Ok(Some(
            host.split(devices.len())
                .into_iter()
                .zip(devices)
                .map(|(h, d)| h.into_batch(n, f, d))
                .collect(),
        ))
    }

    /// Skips `k` batches (resuming inside an epoch).
    pub fn skip(&mut self, k: usize) -> Result<()> {
        for _ in 0..k {
            if self.next_host()?.is_none() {
                break;
            }
        }
        Ok(())
    }
}

impl Drop for EpochStream {
    fn drop(&mut self) {
        // Unblock and end the reader threads: their sends fail once the receivers are gone.
        self.rx.clear();
        for h in self.handles.drain(..) {
            let _ = h.join();
        }
    }
}

/// Statistics of the training split that the run saves: input normalisation, output scales,
/// and the typical speed and width the risk field starts from.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Stats {
    /// Windows measured.
    pub windows: usize,
    /// Mean of each step feature over present steps of every agent.
    pub feature_mean: Vec<f32>,
    /// Standard deviation of each step feature (floored at 1e-3).
    pub feature_std: Vec<f32>,
    /// RMS of the ego future minus its constant-velocity extrapolation (m), [25 * 2].
    pub pos_scale: Vec<f32>,
    /// The same for the velocity (m/s), [25 * 2].
    pub vel_scale: Vec<f32>,
    /// Mean ego speed at t0 (m/s).
    pub mean_speed_mps: f64,
    /// Mean ego width (m).
    pub mean_width_m: f64,
}

/// Floor of the output scales (m and m/s): a split without motion still trains.
pub const MIN_SCALE: f32 = 0.05;

impl WindowFiles {
    /// Measures [`Stats`] on `split`, over at most `max_windows` windows in file order.
    pub fn statistics(&self, split: &str, max_windows: usize) -> Result<Stats> {
        let f = self.features;
        let n = self.neighbours;
        let mut sum = vec![0f64; f];
        let mut sq = vec![0f64; f];
        let mut count = 0f64;
        let mut res = vec![0f64; FUTURE_STEPS * 4];
        let (mut speed, mut width, mut windows) = (0f64, 0f64, 0usize);
        let assemblers = Assemblers::new(1);
        'outer: for (k, g, _) in &self.row_groups {
            let file = &self.opened[*k];
            for c in read_chunk(file, assemblers.of(*k, file)?, *g, split, n, None)? {
                for r in 0..c.rows {
                    if windows >= max_windows {
                        break 'outer;
                    }
                    windows += 1;
                    let mut add = |step: &[f32]| {
                        for (i, v) in step.iter().enumerate() {
                            sum[i] += *v as f64;
                            sq[i] += (*v as f64) * (*v as f64);
                        }
                        count += 1.0;
                    };
                    let ego = &c.ego_hist[r * HISTORY_STEPS * f..(r + 1) * HISTORY_STEPS * f];
                    for h in 0..HISTORY_STEPS {
                        add(&ego[h * f..(h + 1) * f]);
                    }
                    let nb =
                        &c.nbr_hist[r * n * HISTORY_STEPS * f..(r + 1) * n * HISTORY_STEPS * f];
                    let mask = &c.nbr_hist_mask[r * n * HISTORY_STEPS..(r + 1) * n * HISTORY_STEPS];
                    for (s, m) in mask.iter().enumerate() {
                        if *m > 0.5 {
                            add(&nb[s * f..(s + 1) * f]);
                        }
                    }
                    let last = &ego[(HISTORY_STEPS - 1) * f..(HISTORY_STEPS - 1) * f + 4];
                    let (x, y, vx, vy) = (
                        last[0] as f64,
                        last[1] as f64,
                        last[2] as f64,
                        last[3] as f64,
                    );
                    speed += vx.hypot(vy);
                    width += c.widths[r * (n + 1)] as f64;
                    let fut = &c.ego_future[r * FUTURE_STEPS * 4..(r + 1) * FUTURE_STEPS * 4];
                    for t in 0..FUTURE_STEPS {
                        let dt = (t + 1) as f64 * rhp_schemas::features::STEP_S;
                        let cv = [x + vx * dt, y + vy * dt, vx, vy];
                        for comp in 0..4 {
                            let d = fut[t * 4 + comp] as f64 - cv[comp];
                            res[t * 4 + comp] += d * d;
                        }
                    }
                }
            }
        }
        if windows == 0 {
            return Err(Error::Input(format!(
                "no `{split}` windows in the windows files"
            )));
        }
        let w = windows as f64;
        let mean: Vec<f64> = sum.iter().map(|s| s / count).collect();
        let std: Vec<f32> = sq
            .iter()
            .zip(&mean)
            .map(|(q, m)| ((q / count - m * m).max(0.0).sqrt() as f32).max(1e-3))
            .collect();
        let rms = |comp: std::ops::Range<usize>| -> Vec<f32> {
            (0..FUTURE_STEPS)
                .flat_map(|t| comp.clone().map(move |c| (t, c)))
                .map(|(t, c)| ((res[t * 4 + c] / w).sqrt() as f32).max(MIN_SCALE))
                .collect()
        };
        Ok(Stats {
            windows,
            feature_mean: mean.iter().map(|m| *m as f32).collect(),
            feature_std: std,
            pos_scale: rms(0..2),
            vel_scale: rms(2..4),
            mean_speed_mps: speed / w,
            mean_width_m: width / w,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::RngExt;

    fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .unwrap()
    }

    fn host_bool<const D: usize>(t: Tensor<D, Bool>) -> Vec<bool> {
        t.into_data()
            .convert::<bool>()
            .try_into_vec::<bool>()
            .unwrap()
    }

    /// A host batch of `b` windows with random values and masks.
    fn random_host(b: usize, n: usize, f: usize, seed: u64) -> HostBatch {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut v = |len: usize| (0..len).map(|_| rng.random_range(-50.0..50.0)).collect();
        let hist = v(b * (n + 1) * HISTORY_STEPS * f);
        let ego_future = v(b * FUTURE_STEPS * 4);
        let nbr_endpoints = v(b * n * HORIZONS * 4);
        let mut rng = ChaCha8Rng::seed_from_u64(seed + 1);
        let mut m = |len: usize| {
            (0..len)
                .map(|_| f32::from(rng.random_range(0..2u8)))
                .collect()
        };
        HostBatch {
            rows: b,
            hist,
            nbr_hist_mask: m(b * n * HISTORY_STEPS),
            ego_future,
            nbr_endpoints,
            nbr_endpoints_mask: m(b * n * HORIZONS),
            ..HostBatch::default()
        }
    }

    /// The batch's tensors against the formulas they stand for, built from the host buffers
    /// with tensor operations: masks with the ego present, the last history step, the ego's
    /// endpoints taken from its future at the horizons.
    #[test]
    fn batches_hold_what_the_tensor_formulas_give() {
        let (b, n, f) = (5, 3, STEP_FEATURES.len());
        let h = random_host(b, n, f, 7);
        let d = Device::flex();
        let hist = Tensor::<4>::from_data(
            TensorData::new(h.hist.clone(), [b, n + 1, HISTORY_STEPS, f]),
            &d,
        );
        let nbr_mask = Tensor::<3>::from_data(
            TensorData::new(h.nbr_hist_mask.clone(), [b, n, HISTORY_STEPS]),
            &d,
        );
        let valid = Tensor::cat(vec![Tensor::ones([b, 1, HISTORY_STEPS], &d), nbr_mask], 1)
            .greater_elem(0.5);
        let last = hist
            .clone()
            .slice([0..b, 0..n + 1, HISTORY_STEPS - 1..HISTORY_STEPS, 0..4])
            .reshape([b, n + 1, 4]);
        let fut = Tensor::<3>::from_data(
            TensorData::new(h.ego_future.clone(), [b, FUTURE_STEPS, 4]),
            &d,
        );
        let idx: Vec<i64> = HORIZON_INDEX.iter().map(|i| *i as i64).collect();
        let idx = Tensor::<1, Int>::from_data(TensorData::new(idx, [HORIZONS]), &d);
        let ego_end = fut.clone().select(1, idx).reshape([b, 1, HORIZONS, 4]);
        let nbr_end = Tensor::<4>::from_data(
            TensorData::new(h.nbr_endpoints.clone(), [b, n, HORIZONS, 4]),
            &d,
        );
        let ends = Tensor::cat(vec![ego_end, nbr_end], 1);
        let end_mask = Tensor::<3>::from_data(
            TensorData::new(h.nbr_endpoints_mask.clone(), [b, n, HORIZONS]),
            &d,
        );
        let ends_valid =
            Tensor::cat(vec![Tensor::ones([b, 1, HORIZONS], &d), end_mask], 1).greater_elem(0.5);

        let batch = h.into_batch(n, f, &d);
        assert_eq!(host(batch.hist), host(hist));
        assert_eq!(host_bool(batch.hist_valid), host_bool(valid));
        assert_eq!(host(batch.last_state), host(last));
        assert_eq!(host(batch.ego_future), host(fut));
        assert_eq!(host(batch.endpoints), host(ends));
        assert_eq!(host_bool(batch.endpoints_valid), host_bool(ends_valid));
    }

    #[test]
    fn shards_are_consecutive_windows_of_near_equal_size() {
        let (n, f) = (2, STEP_FEATURES.len());
        let whole = random_host(8, n, f, 3);
        let hist = whole.hist.clone();
        let fut = whole.ego_future.clone();
        let parts = whole.split(3);
        assert_eq!(parts.iter().map(|p| p.rows).collect::<Vec<_>>(), [3, 3, 2]);
        let join = |v: fn(&HostBatch) -> &Vec<f32>| -> Vec<f32> {
            parts.iter().flat_map(|p| v(p).iter().copied()).collect()
        };
        assert_eq!(join(|p| &p.hist), hist);
        assert_eq!(join(|p| &p.ego_future), fut);
        assert_eq!(parts[2].nbr_endpoints.len(), 2 * n * HORIZONS * 4);
        // More parts than windows: one window each.
        assert_eq!(random_host(2, n, f, 1).split(4).len(), 2);
        assert_eq!(random_host(2, n, f, 1).split(1).len(), 1);
    }

    /// The decode threads change nothing of the stream: the same batches in the same order
    /// with 1, 2 and 3 readers (and more readers than row groups).
    #[test]
    fn the_stream_is_the_same_whatever_the_reader_threads() {
        let dir = tempfile::tempdir().unwrap();
        let w = dir.path().join("windows").join("highD");
        std::fs::create_dir_all(&w).unwrap();
        crate::synthetic::write_windows(&w.join("01.parquet"), 70, 3, 1, 16).unwrap();
        crate::synthetic::write_windows(&w.join("02.parquet"), 45, 3, 2, 8).unwrap();
        let files = WindowFiles::discover(dir.path(), &["highD".into()]).unwrap();
        let epoch = |readers: usize| -> Vec<Vec<f32>> {
            let mut s = files.clone().with_readers(readers).stream(StreamOptions {
                split: "train".into(),
                batch: 9,
                shuffle_buffer: 20,
                seed: 4,
                epoch: 1,
                prefetch: 3,
                shuffle: true,
                keep_last: true,
            });
            let mut out = Vec::new();
            while let Some(b) = s.next_batch(&Device::flex()).unwrap() {
                out.push(host(b.hist));
            }
            out
        };
        let one = epoch(1);
        let windows: usize =
            one.iter().map(|b| b.len()).sum::<usize>() / (4 * HISTORY_STEPS * STEP_FEATURES.len());
        // 7 train windows in every 10 rows.
        assert_eq!(windows, 49 + 33);
        for k in [2, 3, 64] {
            assert_eq!(epoch(k), one, "{k} readers");
        }
    }
}
