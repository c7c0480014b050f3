//! Building and writing `tracks` files, shared by every dataset reader: the builder lives with
//! the schema in [`rhp_schemas::tracks::TrackRows`] (one vector per column, sorted by agent then
//! frame on write, written atomically with the stage configuration in the metadata) so that the
//! readers, generators and tests of every crate spell the columns out once.
pub use rhp_schemas::tracks::TrackRows;
