//! Enumerations shared by every stage, with the spelling they have in Parquet files.
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

macro_rules! string_enum {
    ($(#[$meta:meta])* $name:ident { $($(#[$vmeta:meta])* $variant:ident => $text:literal),+ $(,)? }) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
        pub enum $name {
            $($(#[$vmeta])* #[serde(rename = $text)] $variant),+
        }

        impl $name {
            /// Every value, in declaration order.
            pub const ALL: &'static [$name] = &[$($name::$variant),+];

            /// The spelling used in files and on the command line.
            pub fn as_str(self) -> &'static str {
                match self { $($name::$variant => $text),+ }
            }
        }

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(self.as_str())
            }
        }

        impl FromStr for $name {
            type Err = String;
            fn from_str(s: &str) -> Result<Self, String> {
                match s {
                    $($text => Ok($name::$variant),)+
                    other => Err(format!(
                        "unknown {} `{}` (expected one of: {})",
                        stringify!($name).to_lowercase(),
                        other,
                        [$($text),+].join(", ")
                    )),
                }
            }
        }
    };
}

string_enum!(
    /// A source dataset; also the folder name under each stage of the store.
    Dataset {
        /// highD: 25 Hz drone recordings of German highways.
        HighD => "highD",
        /// SHRP2 bird's-eye-view reconstructions of naturalistic driving events.
        Shrp2 => "SHRP2",
    }
);

impl Dataset {
    /// The datasets named on a command line (`--datasets highD,SHRP2`): each name trimmed,
    /// empty names and repeats dropped, in the given order. The one check of dataset names
    /// that every stage takes, so that an unknown name (`highd`) is refused the same way
    /// everywhere, with the valid names (bad input, exit code 2).
    ///
    /// ```
    /// use rhp_schemas::enums::Dataset;
    /// let names = ["SHRP2".to_string(), " highD".to_string(), "SHRP2".to_string()];
    /// assert_eq!(Dataset::parse_list(&names).unwrap(), [Dataset::Shrp2, Dataset::HighD]);
    /// let err = Dataset::parse_list(&["highd".to_string()]).unwrap_err().to_string();
    /// assert_eq!(err, "--datasets: unknown dataset `highd` (expected one of: highD, SHRP2; did you mean highD?)");
    /// ```
    pub fn parse_list(names: &[String]) -> crate::Result<Vec<Dataset>> {
        let mut out = Vec::new();
        for name in names.iter().map(|n| n.trim()).filter(|n| !n.is_empty()) {
            let d: Dataset = name.parse().map_err(|e: String| {
                let hint = Dataset::ALL
                    .iter()
                    .find(|d| d.as_str().eq_ignore_ascii_case(name))
                    .map(|d| format!("; did you mean {d}?"))
                    .unwrap_or_default();
                let e = match e.strip_suffix(')') {
                    Some(head) if !hint.is_empty() => format!("{head}{hint})"),
                    _ => e,
                };
                crate::Error::usage(format!("--datasets: {e}"))
            })?;
            if !out.contains(&d) {
                out.push(d);
            }
        }
        if out.is_empty() {
            return Err(crate::Error::usage(format!(
                "--datasets names no dataset (expected one of: {})",
                Dataset::names().join(", ")
            )));
        }
        Ok(out)
    }

    /// [`Dataset::parse_list`] as the names' spellings (for the stages that keep names).
    pub fn parse_names(names: &[String]) -> crate::Result<Vec<String>> {
        Ok(Self::parse_list(names)?
            .into_iter()
            .map(|d| d.as_str().to_string())
            .collect())
    }

    /// Every dataset's name.
    pub fn names() -> Vec<&'static str> {
        Dataset::ALL.iter().map(|d| d.as_str()).collect()
    }
}

string_enum!(
    /// A data split (METHOD.md, Splits).
    Split {
        /// Training split.
        Train => "train",
        /// Validation split.
        Val => "val",
        /// Test split.
        Test => "test",
    }
);

string_enum!(
    /// The dataset's own scenario label (SHRP2); highD windows are `unlabelled`.
    Scenario {
        /// The event contains a crash.
        Crash => "crash",
        /// The event contains a near crash.
        NearCrash => "near_crash",
        /// A safe baseline drive.
        Safe => "safe",
        /// The dataset carries no scenario label (highD).
        Unlabelled => "unlabelled",
    }
);

string_enum!(
    /// The class of a road user.
    AgentClass {
        /// A passenger car.
        Car => "car",
        /// A truck or bus.
        Truck => "truck",
        /// A vehicle of unknown class (SHRP2 radar objects, the SHRP2 ego).
        Vehicle => "vehicle",
    }
);

string_enum!(
    /// Which frames of a track anchor a window (t0); inside a window the steps are always
    /// 5 Hz (`features::WINDOW_HZ`). See `docs/sampling.md`.
    Anchors {
        /// Every 5 Hz step of the recording's clock (the frames a 5 Hz decimation keeps): the
        /// project's default, the same windows from 5 Hz tracks as from raw-rate tracks.
        Window => "window",
        /// Every frame of the tracks (the authors' sampling): with raw-rate tracks (highD at
        /// 25 Hz, SHRP2 at 10 Hz) 5x (highD) or 2x (SHRP2) the anchors of `window`.
        EveryFrame => "every-frame",
    }
);

string_enum!(
    /// How the neighbours of a window are chosen at t0. See `docs/sampling.md`.
    NeighbourSelection {
        /// The N nearest vehicles on the ego's road within the radius (the project's default).
        Nearest => "nearest",
        /// The authors' rule: on the ego's road, the vehicles whose selection field passes the
        /// candidate threshold, the `features::PAPER_PER_SLOT` nearest in each of the
        /// `features::PAPER_SLOTS` slots (left / same / right lane x ahead / behind).
        PaperSlots => "paper-slots",
    }
);

/// The SHRP2 release's event categories, each with its scenario label.
pub const SHRP2_CATEGORIES: [(&str, Scenario); 7] = [
    ("SafeBaseline", Scenario::Safe),
    ("Crash", Scenario::Crash),
    ("NearCrash", Scenario::NearCrash),
    ("NearCrash-NearCrash", Scenario::NearCrash),
    ("SecondaryCrash", Scenario::Crash),
    ("SecondaryNearCrash", Scenario::NearCrash),
    ("Crash-CrashRelevant", Scenario::Crash),
];

impl Scenario {
    /// The scenario label of an SHRP2 release category (`Crash` -> crash, `SafeBaseline` ->
    /// safe, ...); `None` for a category the release does not have.
    pub fn of_shrp2_category(category: &str) -> Option<Scenario> {
        SHRP2_CATEGORIES
            .iter()
            .find(|(c, _)| *c == category)
            .map(|(_, s)| *s)
    }
}

string_enum!(
    /// How `rhp-features` stores windows. See `docs/sampling.md`.
    WindowsLayout {
        /// One row per window with every tensor (`features::windows`): what the loader reads.
        Dense => "dense",
        /// One row per window with its keys and neighbour ids only (`features::windows_keys`);
        /// the tensors are assembled from the `risk` file when read.
        Keys => "keys",
    }
);

#[allow(clippy::derivable_impls)]
impl Default for WindowsLayout {
    fn default() -> Self {
        WindowsLayout::Dense
    }
}

// The enums' derive list is the macro's, so the defaults are written out.
#[allow(clippy::derivable_impls)]
impl Default for Anchors {
    fn default() -> Self {
        Anchors::Window
    }
}

#[allow(clippy::derivable_impls)]
impl Default for NeighbourSelection {
    fn default() -> Self {
        NeighbourSelection::Nearest
    }
}

impl AgentClass {
    /// The numeric code used in tensor features (car 0, truck 1, vehicle 2).
    pub fn code(self) -> f32 {
        match self {
            AgentClass::Car => 0.0,
            AgentClass::Truck => 1.0,
            AgentClass::Vehicle => 2.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_through_text() {
        for d in Dataset::ALL {
            assert_eq!(d.as_str().parse::<Dataset>().unwrap(), *d);
        }
        assert_eq!(
            "near_crash".parse::<Scenario>().unwrap(),
            Scenario::NearCrash
        );
        let err = "Highd".parse::<Dataset>().unwrap_err();
        assert!(err.contains("highD, SHRP2"), "{err}");
        assert_eq!(serde_json::to_string(&Split::Val).unwrap(), "\"val\"");
        assert_eq!(
            Scenario::of_shrp2_category("SecondaryNearCrash"),
            Some(Scenario::NearCrash)
        );
        assert_eq!(Scenario::of_shrp2_category("crash"), None);
        assert_eq!(
            "every-frame".parse::<Anchors>().unwrap(),
            Anchors::EveryFrame
        );
        assert_eq!(
            serde_json::to_string(&NeighbourSelection::PaperSlots).unwrap(),
            "\"paper-slots\""
        );
    }
}
