//! Hostile input for the highD reader: seeded corruptions of a valid recording (truncations,
//! random bytes, huge numbers, NaN and inf, wrong delimiters, UTF-16, header only). The reader
//! must never panic and every error must name the file it concerns.
mod fuzz_common;
use fuzz_common::corrupt;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rhp_ingest::highd::read_recording;
use rhp_ingest::synth::highd::{SynthHighdArgs, generate};
use std::fs;
use std::panic::{AssertUnwindSafe, catch_unwind};

const FILES: [&str; 3] = ["01_recordingMeta.csv", "01_tracksMeta.csv", "01_tracks.csv"];

#[test]
fn corrupted_files_give_errors_naming_the_file_never_panics() {
    let dir = tempfile::tempdir().unwrap();
    let pristine = dir.path().join("pristine");
    generate(&SynthHighdArgs {
        out: pristine.clone(),
        recordings: 1,
        minutes: 0.05,
        seed: 1,
        first_recording: 1,
        truth: false,
        threads: Some(1),
    })
    .unwrap();
    let originals: Vec<Vec<u8>> = FILES
        .iter()
        .map(|f| fs::read(pristine.join(f)).unwrap())
        .collect();
    let work = dir.path().join("work");
    fs::create_dir_all(&work).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let cases = 240;
    let mut errors = 0;
    for case in 0..cases {
        let target = case % 3;
        for (k, f) in FILES.iter().enumerate() {
            let bytes = if k == target {
                corrupt(&mut rng, &originals[k])
            } else {
                originals[k].clone()
            };
            fs::write(work.join(f), bytes).unwrap();
        }
        let result = catch_unwind(AssertUnwindSafe(|| read_recording(&work, "01", 5)));
        let result = result.unwrap_or_else(|_| {
            panic!(
                "case {case}: the reader panicked on a corrupted {}",
                FILES[target]
            )
        });
        if let Err(e) = result {
            errors += 1;
            let message = e.to_string();
            assert!(
                FILES
                    .iter()
                    .any(|f| message.contains(&work.join(f).display().to_string()))
                    || message.contains("--hz"),
                "case {case}: error does not name a file: {message}"
            );
        }
    }
    // Most corruptions must be caught (a few, like a changed decimal digit, are valid data).
    assert!(
        errors > cases / 2,
        "only {errors} of {cases} corruptions were rejected"
    );
}
