//! pandas HDF stores in the "fixed" format, as `DataFrame.to_hdf(path, key='data')` writes them
//! through PyTables, read and written with the HDF5 C library (the `hdf5-metno` binding).
//!
//! Layout (pandas `io/pytables.py`, `FrameFixed`): group `/data` with attributes
//! `pandas_type = "frame"`, `ndim = 2`, `nblocks = K`, `axis0_variety` / `axis1_variety` /
//! `blockI_items_variety = "regular"`, `encoding`, `errors`; datasets `axis0` (the column names,
//! fixed-length strings), `axis1` (the row index), and per block `blockI_items` (its column
//! names) and `blockI_values` (2-D, one dtype; with the attribute `transposed` true, as pandas
//! writes every non-empty block, its shape is rows x items). Every value is read with the file's
//! own HDF5 type (no library conversion) and decoded here, so any integer width, both float
//! widths, bit-field booleans and fixed-length strings are handled the same way.
use super::table::{Column, Format, Frame, Values};
use crate::{Error, Result};
use hdf5_metno as h5;
use hdf5_metno_sys as sys;
use std::ffi::CString;
use std::path::Path;
use sys::h5i::hid_t;
use sys::h5t::{H5T_class_t, H5T_order_t, H5T_sign_t};

/// The key (group) every SHRP2 table is stored under.
pub const KEY: &str = "data";

/// The HDF5 library's current error stack as text.
fn last_error() -> String {
    match h5::Error::query() {
        Ok(e) | Err(e) => e.to_string(),
    }
}

/// Decoded values of one dataset or attribute, with pandas' name of the dtype.
struct Raw {
    dtype: String,
    values: Values,
}

/// Reads every element of a dataset (`is_attr` false) or attribute with its own file type.
fn read_raw(id: hid_t, is_attr: bool, n: usize) -> std::result::Result<Raw, String> {
    h5::sync::sync(|| unsafe {
        let t = if is_attr {
            sys::h5a::H5Aget_type(id)
        } else {
            sys::h5d::H5Dget_type(id)
        };
        if t < 0 {
            return Err("cannot read the HDF5 datatype".to_string());
        }
        let out = decode(t, id, is_attr, n);
        sys::h5t::H5Tclose(t);
        out
    })
}

unsafe fn decode(t: hid_t, id: hid_t, is_attr: bool, n: usize) -> std::result::Result<Raw, String> {
    let size = unsafe { sys::h5t::H5Tget_size(t) };
    let class = unsafe { sys::h5t::H5Tget_class(t) };
    if class == H5T_class_t::H5T_STRING && unsafe { sys::h5t::H5Tis_variable_str(t) } > 0 {
        return Ok(Raw {
            dtype: "variable-length string".into(),
            values: Values::Other(n),
        });
    }
    if !matches!(
        class,
        H5T_class_t::H5T_INTEGER
            | H5T_class_t::H5T_FLOAT
            | H5T_class_t::H5T_BITFIELD
            | H5T_class_t::H5T_ENUM
            | H5T_class_t::H5T_STRING
    ) {
        return Ok(Raw {
            dtype: format!("HDF5 {class:?}").replace("H5T_", "").to_lowercase(),
            values: Values::Other(n),
        });
    }
    let bytes = size
        .checked_mul(n)
        .filter(|b| *b < (1usize << 34))
        .ok_or_else(|| format!("implausible size: {n} values of {size} bytes"))?;
    let mut buf = vec![0u8; bytes];
    let status = unsafe {
        if is_attr {
            sys::h5a::H5Aread(id, t, buf.as_mut_ptr().cast())
        } else {
            sys::h5d::H5Dread(
                id,
                t,
                sys::h5s::H5S_ALL,
                sys::h5s::H5S_ALL,
                sys::h5p::H5P_DEFAULT,
                buf.as_mut_ptr().cast(),
            )
        }
    };
    if status < 0 {
        return Err(format!(
            "cannot read the data (truncated or corrupt file?): {}",
            last_error()
        ));
    }
    let big = unsafe { sys::h5t::H5Tget_order(t) } == H5T_order_t::H5T_ORDER_BE;
    let word = |chunk: &[u8]| -> u64 {
        let mut w = [0u8; 8];
        if big {
            w[8 - chunk.len()..].copy_from_slice(chunk);
            u64::from_be_bytes(w)
        } else {
            w[..chunk.len()].copy_from_slice(chunk);
            u64::from_le_bytes(w)
        }
    };
    Ok(match class {
        H5T_class_t::H5T_FLOAT => match size {
            4 => Raw {
                dtype: "float32".into(),
                values: Values::F64(
                    buf.chunks_exact(4)
                        .map(|c| f32::from_bits(word(c) as u32) as f64)
                        .collect(),
                ),
            },
            8 => Raw {
                dtype: "float64".into(),
                values: Values::F64(
                    buf.chunks_exact(8)
                        .map(|c| f64::from_bits(word(c)))
                        .collect(),
                ),
            },
            other => return Err(format!("{}-byte floats are not supported", other)),
        },
        H5T_class_t::H5T_INTEGER => {
            if !matches!(size, 1 | 2 | 4 | 8) {
                return Err(format!("{size}-byte integers are not supported"));
            }
            let signed = unsafe { sys::h5t::H5Tget_sign(t) } == H5T_sign_t::H5T_SGN_2;
            let bits = 8 * size as u32;
            let values: Vec<i64> = buf
                .chunks_exact(size)
                .map(|c| {
                    let w = word(c);
                    if signed && bits < 64 {
                        ((w << (64 - bits)) as i64) >> (64 - bits)
                    } else {
                        w as i64
                    }
                })
                .collect();
            if !signed && size == 8 && values.iter().any(|&v| v < 0) {
                return Err("uint64 values beyond the int64 range".into());
            }
            Raw {
                dtype: format!("{}int{bits}", if signed { "" } else { "u" }),
                values: Values::I64(values),
            }
        }
        H5T_class_t::H5T_BITFIELD | H5T_class_t::H5T_ENUM if size == 1 => Raw {
            dtype: "bool".into(),
            values: Values::Bool(buf.iter().map(|&b| b != 0).collect()),
        },
        H5T_class_t::H5T_STRING => Raw {
            dtype: format!("S{size}"),
            values: Values::Text(
                buf.chunks_exact(size.max(1))
                    .map(|c| {
                        let end = c.iter().position(|&b| b == 0).unwrap_or(c.len());
                        String::from_utf8_lossy(&c[..end]).trim_end().to_string()
                    })
                    .collect(),
            ),
        },
        _ => Raw {
            dtype: format!("HDF5 {class:?}").replace("H5T_", "").to_lowercase(),
            values: Values::Other(n),
        },
    })
}

fn attr_raw(loc: &h5::Location, name: &str) -> Option<std::result::Result<Raw, String>> {
    let attr = loc.attr(name).ok()?;
    let n = attr.size();
    Some(read_raw(attr.id(), true, n))
}

/// A string attribute; `None` when absent.
fn attr_str(loc: &h5::Location, name: &str) -> std::result::Result<Option<String>, String> {
    match attr_raw(loc, name) {
        None => Ok(None),
        Some(Err(e)) => Err(e),
        Some(Ok(Raw {
            values: Values::Text(v),
            ..
        })) if v.len() == 1 => Ok(v.into_iter().next()),
        Some(Ok(r)) => Err(format!(
            "attribute `{name}` is {}, expected a string",
            r.dtype
        )),
    }
}

/// An integer attribute; `None` when absent.
fn attr_int(loc: &h5::Location, name: &str) -> std::result::Result<Option<i64>, String> {
    match attr_raw(loc, name) {
        None => Ok(None),
        Some(Err(e)) => Err(e),
        Some(Ok(Raw {
            values: Values::I64(v),
            ..
        })) if v.len() == 1 => Ok(Some(v[0])),
        Some(Ok(r)) => Err(format!(
            "attribute `{name}` is {}, expected an integer",
            r.dtype
        )),
    }
}

/// A boolean attribute (PyTables writes numpy booleans as 8-bit bit fields).
fn attr_bool(loc: &h5::Location, name: &str) -> std::result::Result<Option<bool>, String> {
    match attr_raw(loc, name) {
        None => Ok(None),
        Some(Err(e)) => Err(e),
        Some(Ok(Raw {
            values: Values::Bool(v),
            ..
        })) if v.len() == 1 => Ok(Some(v[0])),
        Some(Ok(Raw {
            values: Values::I64(v),
            ..
        })) if v.len() == 1 => Ok(Some(v[0] != 0)),
        Some(Ok(r)) => Err(format!(
            "attribute `{name}` is {}, expected a boolean",
            r.dtype
        )),
    }
}

/// Reads the DataFrame stored under `/data` of a pandas fixed-format store.
pub fn read_frame(path: &Path) -> Result<Frame> {
    let bad = |m: String| Error::input(path, None, None, m);
    let file = h5::File::open(path).map_err(|e| bad(format!("not a readable HDF5 file ({e})")))?;
    let group = file.group(KEY).map_err(|_| {
        bad(format!(
            "no group `/{KEY}`: not a pandas store written with key='{KEY}'"
        ))
    })?;
    let not_pandas = |m: String| bad(format!("not a pandas fixed-format store: {m}"));
    let pandas_type = attr_str(&group, "pandas_type")
        .map_err(&not_pandas)?
        .ok_or_else(|| not_pandas(format!("group `/{KEY}` has no `pandas_type` attribute")))?;
    if pandas_type != "frame" {
        return Err(not_pandas(format!(
            "pandas_type is `{pandas_type}`, expected `frame` (a DataFrame in the fixed format; \
             `frame_table` is format='table')"
        )));
    }
    let ndim = attr_int(&group, "ndim").map_err(&not_pandas)?;
    if ndim != Some(2) {
        return Err(not_pandas(format!("ndim is {ndim:?}, expected 2")));
    }
    let nblocks = attr_int(&group, "nblocks")
        .map_err(&not_pandas)?
        .ok_or_else(|| not_pandas("no `nblocks` attribute".into()))?;
    if !(0..=10_000).contains(&nblocks) {
        return Err(not_pandas(format!("nblocks is {nblocks}")));
    }
    for key in ["axis0", "axis1"] {
        let variety = attr_str(&group, &format!("{key}_variety")).map_err(&not_pandas)?;
        if variety.as_deref() != Some("regular") {
            return Err(not_pandas(format!(
                "`{key}_variety` is {variety:?}, expected `regular` (MultiIndex is not supported)"
            )));
        }
    }
    let dataset = |name: &str| {
        group
            .dataset(name)
            .map_err(|_| not_pandas(format!("no dataset `/{KEY}/{name}`")))
    };
    let strings = |name: &str| -> Result<Vec<String>> {
        let ds = dataset(name)?;
        match read_raw(ds.id(), false, ds.size())
            .map_err(|e| bad(format!("`/{KEY}/{name}`: {e}")))?
        {
            Raw {
                values: Values::Text(v),
                ..
            } => Ok(v),
            Raw { dtype, .. } => Err(not_pandas(format!(
                "`/{KEY}/{name}` is {dtype}, expected column names"
            ))),
        }
    };
    let names = strings("axis0")?;
    let axis1 = dataset("axis1")?;
    let shape1 = axis1.shape();
    if shape1.len() != 1 {
        return Err(not_pandas(format!(
            "`/{KEY}/axis1` has shape {shape1:?}, expected 1-D"
        )));
    }
    let rows = shape1[0];
    let mut columns: Vec<Option<Column>> = vec![None; names.len()];
    for i in 0..nblocks {
        let items = strings(&format!("block{i}_items"))?;
        let key = format!("block{i}_values");
        let ds = dataset(&key)?;
        let shape = ds.shape();
        let transposed = attr_bool(&ds, "transposed")
            .map_err(&not_pandas)?
            .unwrap_or(false);
        let expected = if transposed {
            vec![rows, items.len()]
        } else {
            vec![items.len(), rows]
        };
        let empty = rows == 0 || items.is_empty();
        if shape != expected && !empty {
            return Err(not_pandas(format!(
                "`/{KEY}/{key}` has shape {shape:?}, expected {expected:?} ({} rows, {} items, transposed {transposed})",
                rows,
                items.len()
            )));
        }
        let raw = if empty {
            Raw {
                dtype: "empty".into(),
                values: Values::F64(Vec::new()),
            }
        } else {
            read_raw(ds.id(), false, rows * items.len())
                .map_err(|e| bad(format!("`/{KEY}/{key}`: {e}")))?
        };
        for (j, item) in items.iter().enumerate() {
            let pick = |k: usize| {
                if transposed {
                    k * items.len() + j
                } else {
                    j * rows + k
                }
            };
            let values = match &raw.values {
                _ if empty => Values::F64(vec![0.0; rows]),
                Values::F64(v) => Values::F64((0..rows).map(|k| v[pick(k)]).collect()),
                Values::I64(v) => Values::I64((0..rows).map(|k| v[pick(k)]).collect()),
                Values::Bool(v) => Values::Bool((0..rows).map(|k| v[pick(k)]).collect()),
                Values::Text(v) => Values::Text((0..rows).map(|k| v[pick(k)].clone()).collect()),
                Values::Other(_) => Values::Other(rows),
            };
            let at = names.iter().position(|n| n == item).ok_or_else(|| {
                not_pandas(format!(
                    "block {i} holds `{item}`, which `axis0` does not list"
                ))
            })?;
            columns[at] = Some(Column {
                name: item.clone(),
                dtype: raw.dtype.clone(),
                values,
                first_null: None,
            });
        }
    }
    let columns = columns
        .into_iter()
        .zip(&names)
        .map(|(c, name)| c.ok_or_else(|| not_pandas(format!("column `{name}` is in no block"))))
        .collect::<Result<Vec<_>>>()?;
    Ok(Frame {
        file: path.to_path_buf(),
        format: Format::H5,
        columns,
        rows,
        csv_lines: Vec::new(),
    })
}

/// A column to write: name and values.
#[derive(Debug, Clone, Copy)]
pub enum Data<'a> {
    /// A float64 column.
    F64(&'a str, &'a [f64]),
    /// An int64 column.
    I64(&'a str, &'a [i64]),
}

impl Data<'_> {
    fn name(&self) -> &str {
        match self {
            Data::F64(n, _) | Data::I64(n, _) => n,
        }
    }
    fn len(&self) -> usize {
        match self {
            Data::F64(_, v) => v.len(),
            Data::I64(_, v) => v.len(),
        }
    }
}

fn h5err(path: &Path, what: &str, e: impl std::fmt::Display) -> Error {
    Error::io(
        path.to_path_buf(),
        std::io::Error::other(format!("{what}: {e}")),
    )
}

/// Writes a fixed-length UTF-8 string attribute (as PyTables writes Python strings).
fn put_str_attr(path: &Path, loc: hid_t, name: &str, value: &str) -> Result<()> {
    put_attr(path, name, |space| unsafe {
        let t = string_type(value.len());
        let cname = CString::new(name).expect("attribute names have no NUL");
        let a = sys::h5a::H5Acreate2(
            loc,
            cname.as_ptr(),
            t,
            space,
            sys::h5p::H5P_DEFAULT,
            sys::h5p::H5P_DEFAULT,
        );
        let mut bytes = value.as_bytes().to_vec();
        bytes.push(0);
        let ok = a >= 0 && sys::h5a::H5Awrite(a, t, bytes.as_ptr().cast()) >= 0;
        if a >= 0 {
            sys::h5a::H5Aclose(a);
        }
        sys::h5t::H5Tclose(t);
        ok
    })
}

/// Writes a scalar attribute of a predefined type from its little-endian bytes.
fn put_scalar_attr(path: &Path, loc: hid_t, name: &str, ty: hid_t, bytes: &[u8]) -> Result<()> {
    put_attr(path, name, |space| unsafe {
        let cname = CString::new(name).expect("attribute names have no NUL");
        let a = sys::h5a::H5Acreate2(
            loc,
            cname.as_ptr(),
            ty,
            space,
            sys::h5p::H5P_DEFAULT,
            sys::h5p::H5P_DEFAULT,
        );
        let ok = a >= 0 && sys::h5a::H5Awrite(a, ty, bytes.as_ptr().cast()) >= 0;
        if a >= 0 {
            sys::h5a::H5Aclose(a);
        }
        ok
    })
}

fn put_attr(path: &Path, name: &str, f: impl FnOnce(hid_t) -> bool) -> Result<()> {
    let ok = h5::sync::sync(|| unsafe {
        let space = sys::h5s::H5Screate(sys::h5s::H5S_class_t::H5S_SCALAR);
        let ok = space >= 0 && f(space);
        if space >= 0 {
            sys::h5s::H5Sclose(space);
        }
        ok
    });
    if ok {
        Ok(())
    } else {
        Err(h5err(
            path,
            &format!("writing attribute `{name}`"),
            last_error(),
        ))
    }
}

/// A fixed-length, NUL-terminated UTF-8 string type of `len` bytes (at least 1).
unsafe fn string_type(len: usize) -> hid_t {
    unsafe {
        let t = sys::h5t::H5Tcopy(*h5::globals::H5T_C_S1);
        sys::h5t::H5Tset_size(t, len.max(1));
        sys::h5t::H5Tset_strpad(t, sys::h5t::H5T_str_t::H5T_STR_NULLTERM);
        sys::h5t::H5Tset_cset(t, sys::h5t::H5T_cset_t::H5T_CSET_UTF8);
        t
    }
}

/// A creation property list of `class` with object modification times off, so that a file's
/// bytes depend on its content only (the generator is deterministic to the byte).
unsafe fn untimed(class: hid_t) -> hid_t {
    unsafe {
        let p = sys::h5p::H5Pcreate(class);
        if p >= 0 {
            sys::h5p::H5Pset_obj_track_times(p, 0);
        }
        p
    }
}

/// Creates and fills a contiguous dataset `name` of type `ty` and shape `dims` under `group`
/// from its bytes (row-major); returns its id (to be closed by the caller) or an error.
fn put_dataset(
    path: &Path,
    group: hid_t,
    name: &str,
    ty: hid_t,
    dims: &[u64],
    bytes: &[u8],
) -> Result<hid_t> {
    let id = h5::sync::sync(|| unsafe {
        let dims: Vec<sys::h5::hsize_t> = dims.iter().map(|&d| d as sys::h5::hsize_t).collect();
        let space = sys::h5s::H5Screate_simple(dims.len() as i32, dims.as_ptr(), std::ptr::null());
        let dcpl = untimed(*h5::globals::H5P_DATASET_CREATE);
        let cname = CString::new(name).expect("dataset names have no NUL");
        let d = sys::h5d::H5Dcreate2(
            group,
            cname.as_ptr(),
            ty,
            space,
            sys::h5p::H5P_DEFAULT,
            dcpl,
            sys::h5p::H5P_DEFAULT,
        );
        let ok = d >= 0
            && (bytes.is_empty()
                || sys::h5d::H5Dwrite(
                    d,
                    ty,
                    sys::h5s::H5S_ALL,
                    sys::h5s::H5S_ALL,
                    sys::h5p::H5P_DEFAULT,
                    bytes.as_ptr().cast(),
                ) >= 0);
        sys::h5p::H5Pclose(dcpl);
        sys::h5s::H5Sclose(space);
        if !ok && d >= 0 {
            sys::h5d::H5Dclose(d);
            return -1;
        }
        d
    });
    if id < 0 {
        return Err(h5err(path, &format!("writing `{name}`"), last_error()));
    }
    Ok(id)
}

fn close_dataset(id: hid_t) {
    h5::sync::sync(|| unsafe { sys::h5d::H5Dclose(id) });
}

/// Writes a 1-D dataset of fixed-length strings (an index of column names) with its attributes.
fn put_strings(path: &Path, group: hid_t, name: &str, values: &[&str]) -> Result<()> {
    let len = values.iter().map(|s| s.len()).max().unwrap_or(1).max(1);
    let mut buf = vec![0u8; len * values.len()];
    for (i, s) in values.iter().enumerate() {
        buf[i * len..i * len + s.len()].copy_from_slice(s.as_bytes());
    }
    let t = h5::sync::sync(|| unsafe { string_type(len) });
    let d = put_dataset(path, group, name, t, &[values.len() as u64], &buf);
    h5::sync::sync(|| unsafe { sys::h5t::H5Tclose(t) });
    let d = d?;
    let out = array_attrs(path, d, Some("string"), true);
    close_dataset(d);
    out
}

/// PyTables' bookkeeping attributes of an array node (`CLASS`, `VERSION`, `FLAVOR`), pandas'
/// `transposed` flag, and for index nodes `kind`.
fn array_attrs(path: &Path, id: hid_t, kind: Option<&str>, transposed: bool) -> Result<()> {
    put_str_attr(path, id, "CLASS", "ARRAY")?;
    put_str_attr(path, id, "VERSION", "2.4")?;
    put_str_attr(path, id, "FLAVOR", "numpy")?;
    if let Some(kind) = kind {
        put_str_attr(path, id, "kind", kind)?;
    }
    put_scalar_attr(
        path,
        id,
        "transposed",
        *h5::globals::H5T_STD_B8LE,
        &[u8::from(transposed)],
    )
}

/// Writes `columns` (all of one length) as a DataFrame under `/data` of a new pandas
/// fixed-format store at `path`, with a default integer row index: a float64 block and an
/// int64 block, as `DataFrame.to_hdf(path, key='data')` lays them out (pandas orders blocks
/// by its own rules; readers go by `blockI_items`).
pub fn write_frame(path: &Path, columns: &[Data<'_>]) -> Result<()> {
    let rows = columns.first().map_or(0, Data::len);
    if columns.iter().any(|c| c.len() != rows) {
        return Err(h5err(
            path,
            "writing a frame",
            "columns of different lengths",
        ));
    }
    let cpath =
        CString::new(path.to_string_lossy().as_bytes()).map_err(|e| h5err(path, "file name", e))?;
    let file = h5::sync::sync(|| unsafe {
        let fcpl = untimed(*h5::globals::H5P_FILE_CREATE);
        let f = sys::h5f::H5Fcreate(
            cpath.as_ptr(),
            sys::h5f::H5F_ACC_TRUNC,
            fcpl,
            sys::h5p::H5P_DEFAULT,
        );
        sys::h5p::H5Pclose(fcpl);
        f
    });
    if file < 0 {
        return Err(h5err(path, "creating", last_error()));
    }
    let group = h5::sync::sync(|| unsafe {
        let gcpl = untimed(*h5::globals::H5P_GROUP_CREATE);
        let cname = CString::new(KEY).expect("no NUL");
        let g = sys::h5g::H5Gcreate2(
            file,
            cname.as_ptr(),
            sys::h5p::H5P_DEFAULT,
            gcpl,
            sys::h5p::H5P_DEFAULT,
        );
        sys::h5p::H5Pclose(gcpl);
        g
    });
    let body = if group < 0 {
        Err(h5err(path, "creating /data", last_error()))
    } else {
        write_body(path, file, group, columns, rows)
    };
    let closed = h5::sync::sync(|| unsafe {
        if group >= 0 {
            sys::h5g::H5Gclose(group);
        }
        sys::h5f::H5Fclose(file) >= 0
    });
    body?;
    if !closed {
        return Err(h5err(path, "closing", last_error()));
    }
    Ok(())
}

fn write_body(path: &Path, root: hid_t, g: hid_t, columns: &[Data<'_>], rows: usize) -> Result<()> {
    put_str_attr(path, root, "CLASS", "GROUP")?;
    put_str_attr(path, root, "PYTABLES_FORMAT_VERSION", "2.1")?;
    put_str_attr(path, root, "VERSION", "1.0")?;
    put_str_attr(path, g, "CLASS", "GROUP")?;
    put_str_attr(path, g, "VERSION", "1.0")?;
    put_str_attr(path, g, "pandas_type", "frame")?;
    put_str_attr(path, g, "pandas_version", "0.15.2")?;
    put_str_attr(path, g, "encoding", "UTF-8")?;
    put_str_attr(path, g, "errors", "strict")?;
    let i64_type = *h5::globals::H5T_STD_I64LE;
    let f64_type = *h5::globals::H5T_IEEE_F64LE;
    put_scalar_attr(path, g, "ndim", i64_type, &2i64.to_le_bytes())?;
    put_str_attr(path, g, "axis0_variety", "regular")?;
    put_str_attr(path, g, "axis1_variety", "regular")?;
    let names: Vec<&str> = columns.iter().map(Data::name).collect();
    put_strings(path, g, "axis0", &names)?;
    let index: Vec<u8> = (0..rows as i64).flat_map(i64::to_le_bytes).collect();
    let axis1 = put_dataset(path, g, "axis1", i64_type, &[rows as u64], &index)?;
    let attrs = array_attrs(path, axis1, Some("integer"), true);
    close_dataset(axis1);
    attrs?;

    let floats: Vec<(&str, Vec<u8>)> = columns
        .iter()
        .filter_map(|c| match c {
            Data::F64(n, v) => Some((*n, v.iter().flat_map(|x| x.to_le_bytes()).collect())),
            Data::I64(..) => None,
        })
        .collect();
    let ints: Vec<(&str, Vec<u8>)> = columns
        .iter()
        .filter_map(|c| match c {
            Data::I64(n, v) => Some((*n, v.iter().flat_map(|x| x.to_le_bytes()).collect())),
            Data::F64(..) => None,
        })
        .collect();
    let mut block = 0;
    for (cols, ty) in [(&floats, f64_type), (&ints, i64_type)] {
        if !cols.is_empty() {
            write_block(path, g, block, cols, ty, rows)?;
            block += 1;
        }
    }
    put_scalar_attr(path, g, "nblocks", i64_type, &(block as i64).to_le_bytes())
}

/// One block of 8-byte columns (little-endian bytes per column), stored transposed
/// (rows x items, row-major) as pandas stores every non-empty block.
fn write_block(
    path: &Path,
    g: hid_t,
    i: usize,
    cols: &[(&str, Vec<u8>)],
    ty: hid_t,
    rows: usize,
) -> Result<()> {
    let n = cols.len();
    let mut values = vec![0u8; rows * n * 8];
    for (j, (_, v)) in cols.iter().enumerate() {
        for r in 0..rows {
            values[(r * n + j) * 8..(r * n + j + 1) * 8].copy_from_slice(&v[r * 8..(r + 1) * 8]);
        }
    }
    let d = put_dataset(
        path,
        g,
        &format!("block{i}_values"),
        ty,
        &[rows as u64, n as u64],
        &values,
    )?;
    let attrs = array_attrs(path, d, None, true);
    close_dataset(d);
    attrs?;
    let items: Vec<&str> = cols.iter().map(|(name, _)| *name).collect();
    put_strings(path, g, &format!("block{i}_items"), &items)?;
    put_str_attr(path, g, &format!("block{i}_items_variety"), "regular")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn written_frames_read_back_including_empty_ones() {
        let dir = tempfile::tempdir().unwrap();
        for rows in [0usize, 1, 5] {
            let p = dir.path().join(format!("f{rows}.h5"));
            let a: Vec<i64> = (0..rows as i64).map(|r| 7 * r - 3).collect();
            let b: Vec<f64> = (0..rows).map(|r| r as f64 * 0.5 - 1.0).collect();
            let c: Vec<i64> = (0..rows as i64).collect();
            write_frame(
                &p,
                &[Data::I64("a", &a), Data::F64("b", &b), Data::I64("c", &c)],
            )
            .unwrap();
            let f = read_frame(&p).unwrap();
            assert_eq!(f.rows, rows);
            let names: Vec<&str> = f.columns.iter().map(|c| c.name.as_str()).collect();
            assert_eq!(names, ["a", "b", "c"]);
            assert_eq!(f.i64s("a").unwrap(), a);
            assert_eq!(f.f64s("b").unwrap(), b);
            assert_eq!(f.i64s("c").unwrap(), c);
        }
    }
}
