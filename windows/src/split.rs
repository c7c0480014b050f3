//! Splits and scenario labels (METHOD.md): highD by vehicle id within each recording, SHRP2 by
//! a stable hash of the event id; the SHRP2 scenario from the category of the tracks file.
use rhp_schemas::enums::{Dataset, Scenario, Split};

/// The split of a highD ego: `id <= 0.7 max_id` train, `<= 0.8 max_id` validation, the rest test,
/// where `max_id` is the largest vehicle id of the recording.
pub fn highd_split(id: i64, max_id: i64) -> Split {
    let (id, max) = (id as f64, max_id as f64);
    if id <= 0.7 * max {
        Split::Train
    } else if id <= 0.8 * max {
        Split::Val
    } else {
        Split::Test
    }
}

/// The split of a SHRP2 event: 70 / 10 / 20 by the BLAKE3 hash of its id (stable across runs
/// and machines).
pub fn shrp2_split(event_id: &str) -> Split {
    let h = blake3::hash(event_id.as_bytes());
    let mut first = [0u8; 8];
    first.copy_from_slice(&h.as_bytes()[..8]);
    match u64::from_le_bytes(first) % 100 {
        0..70 => Split::Train,
        70..80 => Split::Val,
        _ => Split::Test,
    }
}

/// The split of a window's ego: every window of one (recording, ego) gets the same split.
pub fn split_of(dataset: Dataset, recording: &str, ego_id: i64, max_id: i64) -> Split {
    match dataset {
        Dataset::HighD => highd_split(ego_id, max_id),
        Dataset::Shrp2 => shrp2_split(recording),
    }
}

/// The scenario label of a tracks file: highD is unlabelled; a SHRP2 file is named after its
/// category (`Crash.parquet`, `SafeBaseline_3.parquet`), which maps to crash / near-crash / safe.
/// `None` for an unknown SHRP2 category.
pub fn scenario_of(dataset: Dataset, file_stem: &str) -> Option<Scenario> {
    match dataset {
        Dataset::HighD => Some(Scenario::Unlabelled),
        Dataset::Shrp2 => {
            // strip a chunk suffix `_k`
            let category = match file_stem.rsplit_once('_') {
                Some((c, k)) if !k.is_empty() && k.bytes().all(|b| b.is_ascii_digit()) => c,
                _ => file_stem,
            };
            Scenario::of_shrp2_category(category)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn highd_thresholds() {
        assert_eq!(highd_split(70, 100), Split::Train);
        assert_eq!(highd_split(71, 100), Split::Val);
        assert_eq!(highd_split(80, 100), Split::Val);
        assert_eq!(highd_split(81, 100), Split::Test);
        assert_eq!(highd_split(100, 100), Split::Test);
    }

    #[test]
    fn shrp2_is_stable_and_roughly_70_10_20() {
        assert_eq!(shrp2_split("12345"), shrp2_split("12345"));
        let mut counts = [0usize; 3];
        for i in 0..10_000 {
            counts[shrp2_split(&i.to_string()) as usize] += 1;
        }
        assert!((6700..7300).contains(&counts[0]), "{counts:?}");
        assert!((800..1200).contains(&counts[1]), "{counts:?}");
        assert!((1800..2200).contains(&counts[2]), "{counts:?}");
    }

    #[test]
    fn scenario_from_category_file_names() {
        assert_eq!(
            scenario_of(Dataset::Shrp2, "SafeBaseline_3"),
            Some(Scenario::Safe)
        );
        assert_eq!(
            scenario_of(Dataset::Shrp2, "NearCrash-NearCrash"),
            Some(Scenario::NearCrash)
        );
        assert_eq!(scenario_of(Dataset::Shrp2, "Crash"), Some(Scenario::Crash));
        assert_eq!(scenario_of(Dataset::Shrp2, "Parking"), None);
        assert_eq!(
            scenario_of(Dataset::HighD, "01"),
            Some(Scenario::Unlabelled)
        );
    }
}
