//! Generators of raw recordings in each dataset's exact format, from traffic simulations: highD's
//! three CSVs at 25 Hz ([`highd`]) and SHRP2's release folder of pandas `.h5` stores
//! ([`shrp2`]).
pub mod highd;
pub mod shrp2;
