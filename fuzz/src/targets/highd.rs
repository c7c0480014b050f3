//! The highD reader (`rhp_ingest::highd::read_recording`) on a CSV triplet of which one file is
//! mutated ([`mutate_csv`]): fields, rows, headers, blank lines, CRLF, bytes.
use super::{put, read, tracks_non_finite};
use crate::mutate::mutate_csv;
use crate::{Outcome, Target, Verdict};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use rhp_ingest::highd::read_recording;
use rhp_ingest::synth::highd::{SynthHighdOptions, generate};
use std::path::Path;

/// The three files of recording 01.
pub const FILES: [&str; 3] = ["01_recordingMeta.csv", "01_tracksMeta.csv", "01_tracks.csv"];

/// The highD target.
pub struct HighdTarget {
    pristine: Vec<Vec<u8>>,
}

impl HighdTarget {
    /// Generates one short recording (3 s, a few vehicles) under `setup`.
    pub fn new(setup: &Path) -> Result<Self, String> {
        let out = setup.join("highD");
        generate(&SynthHighdOptions {
            out: out.clone(),
            recordings: 1,
            minutes: 0.05,
            seed: 1,
            first_recording: 1,
            truth: false,
            threads: Some(1),
        })
        .map_err(|e| e.to_string())?;
        let pristine = FILES
            .iter()
            .map(|f| read(&out.join(f)))
            .collect::<Result<_, _>>()?;
        Ok(HighdTarget { pristine })
    }
}

impl Target for HighdTarget {
    fn name(&self) -> &'static str {
        "highd"
    }

    fn case(&self, rng: &mut ChaCha8Rng, dir: &Path) -> Outcome {
        let target = rng.random_range(0..FILES.len());
        for (k, f) in FILES.iter().enumerate() {
            if k == target {
                put(&dir.join(f), &mutate_csv(rng, &self.pristine[k]));
            } else {
                put(&dir.join(f), &self.pristine[k]);
            }
        }
        let verdict = match read_recording(dir, "01", 5) {
            Err(e) => Verdict::Rejected(e.to_string()),
            Ok(r) => match tracks_non_finite(&r.tracks) {
                Some(m) => Verdict::Invalid(m),
                None => Verdict::Accepted,
            },
        };
        Outcome {
            what: format!("{} mutated", FILES[target]),
            inputs: FILES.iter().map(|f| dir.join(f)).collect(),
            verdict,
        }
    }
}
