//! Reading a raw SHRP2 table whichever format it came in: the one place that knows every
//! reader (the pandas HDF one in [`super::h5`], the CSV and Parquet ones in [`super::table`]).
//! It sits above both, so that the HDF5 reader can build its frames from the table's types
//! without the table module calling back into it.
use super::table::{Format, Frame, read_csv, read_parquet};
use crate::{Error, Result};
use std::path::Path;

impl Frame {
    /// Reads `path` in the format its extension says.
    pub fn read(path: &Path) -> Result<Frame> {
        match Format::of(path) {
            Some(Format::H5) => super::h5::read_frame(path),
            Some(Format::Csv) => read_csv(path),
            Some(Format::Parquet) => read_parquet(path),
            None => Err(Error::input(
                path,
                None,
                None,
                "unknown extension (expected .h5, .csv or .parquet)",
            )),
        }
    }
}
