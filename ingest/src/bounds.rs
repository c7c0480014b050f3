//! The physical bounds every raw value is checked against where it enters, on every row read
//! (the rows a decimation then drops included), by the highD and SHRP2 readers alike: the one
//! home of those bounds (docs/raw-input.md lists them).
//!
//! Every numeric field must be a finite number (the readers refuse `NaN`, `inf` and `-inf`).
//! The fields the pipeline converts must also lie within these bounds:
//! - positions within the recording's extent plus [`Bounds::position_margin_m`]: for highD
//!   (image frame, upper-left corner of the box) `x` within `0..`[`HIGHD_SECTION_LENGTH_M`] and
//!   `y` within the span of the recording's own lane markings (which include the road edges),
//!   the markings themselves within `0..`[`HIGHD_SECTION_LENGTH_M`]; for an SHRP2 event (whose
//!   ego starts at the origin) `|x|` and `|y|` at most the distance covered at
//!   [`Bounds::max_speed_m_s`] over the event's duration;
//! - speeds and velocity components: `|v|` at most [`Bounds::max_speed_m_s`];
//! - accelerations: `|a|` at most [`Bounds::max_accel_m_s2`];
//! - sizes: positive, lengths at most [`Bounds::max_length_m`] and widths at most
//!   [`Bounds::max_width_m`] (a truck's);
//! - SHRP2 headings `|psi|` at most [`MAX_HEADING_RAD`] and yaw rates at most
//!   [`MAX_YAW_RATE_RAD_S`] (fixed: far beyond any vehicle's).
//!
//! The bounds a real recording may exceed are options ([`crate::options::IngestOptions::bounds`],
//! `rhp-ingest --max-speed`, `--max-accel`, `--max-length`, `--max-width`,
//! `--position-margin`), never a silent clamp: a value outside them fails its unit, naming the
//! file, the line (CSV) or row, the column and the bound. Columns the pipeline does not convert
//! (highD's sight distances, headways, time to collision...) are checked finite only.
use std::fmt;

/// Length of the road section a highD recording covers (m, image x), its recording extent
/// along the road.
pub const HIGHD_SECTION_LENGTH_M: f64 = 420.0;
/// Largest SHRP2 heading magnitude (rad): headings may be unwrapped, but not by 16 turns.
pub const MAX_HEADING_RAD: f64 = 100.0;
/// Largest SHRP2 yaw rate magnitude (rad/s): nearly 5 turns a second.
pub const MAX_YAW_RATE_RAD_S: f64 = 30.0;

/// The bounds of raw values that a real recording may exceed, each an `rhp-ingest` flag.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bounds {
    /// Largest speed, and largest magnitude of a velocity component (m/s; `--max-speed`).
    pub max_speed_m_s: f64,
    /// Largest magnitude of an acceleration (m/s^2; `--max-accel`).
    pub max_accel_m_s2: f64,
    /// Largest vehicle length (m; `--max-length`).
    pub max_length_m: f64,
    /// Largest vehicle width (m; `--max-width`).
    pub max_width_m: f64,
    /// How far (m) a position may lie outside the recording's extent (`--position-margin`).
    pub position_margin_m: f64,
}

impl Bounds {
    /// The defaults: 100 m/s (360 km/h), 50 m/s^2 (about 5 g), 30 m long (beyond any road
    /// train of the datasets' countries), 5 m wide, a 100 m margin.
    pub const DEFAULT: Bounds = Bounds {
        max_speed_m_s: 100.0,
        max_accel_m_s2: 50.0,
        max_length_m: 30.0,
        max_width_m: 5.0,
        position_margin_m: 100.0,
    };

    /// Each bound must be a positive finite number (the margin may be 0): an error message
    /// naming the flag otherwise.
    pub fn validate(&self) -> Result<(), String> {
        for (flag, v, zero_ok) in [
            ("--max-speed", self.max_speed_m_s, false),
            ("--max-accel", self.max_accel_m_s2, false),
            ("--max-length", self.max_length_m, false),
            ("--max-width", self.max_width_m, false),
            ("--position-margin", self.position_margin_m, true),
        ] {
            if !(v.is_finite() && (v > 0.0 || (zero_ok && v == 0.0))) {
                return Err(format!(
                    "{flag} must be a {} finite number, got {v}",
                    if zero_ok { "non-negative" } else { "positive" }
                ));
            }
        }
        Ok(())
    }

    /// Checks one value of a column holding `quantity`: `Err` with a message naming the bound
    /// (and the flag that sets it) when the value is outside it.
    pub fn check(&self, quantity: &Quantity, value: f64) -> Result<(), String> {
        if !value.is_finite() {
            return Err(format!("{} is not a finite number", show(value)));
        }
        let beyond = |what: &str, unit: &str, limit: f64, flag: &str| {
            Err(format!(
                "{} {unit} is beyond the {what} bound |{}| <= {} {unit} ({flag})",
                show(value),
                quantity.symbol(),
                show(limit)
            ))
        };
        match quantity {
            Quantity::Position(extent) => {
                let (lo, hi) = extent.with_margin(self.position_margin_m);
                if value < lo || value > hi {
                    return Err(format!(
                        "{} m is outside the position bound {}..{} m ({} plus the {} m --position-margin)",
                        show(value),
                        show(lo),
                        show(hi),
                        extent,
                        show(self.position_margin_m)
                    ));
                }
            }
            Quantity::Speed if value.abs() > self.max_speed_m_s => {
                return beyond("speed", "m/s", self.max_speed_m_s, "--max-speed");
            }
            Quantity::Acceleration if value.abs() > self.max_accel_m_s2 => {
                return beyond("acceleration", "m/s^2", self.max_accel_m_s2, "--max-accel");
            }
            Quantity::Length | Quantity::Width if value <= 0.0 => {
                return Err(format!(
                    "{} m is not a positive size (sizes must be > 0 m)",
                    show(value)
                ));
            }
            Quantity::Length if value > self.max_length_m => {
                return Err(format!(
                    "{} m is beyond the length bound 0 < length <= {} m (--max-length)",
                    show(value),
                    show(self.max_length_m)
                ));
            }
            Quantity::Width if value > self.max_width_m => {
                return Err(format!(
                    "{} m is beyond the width bound 0 < width <= {} m (--max-width)",
                    show(value),
                    show(self.max_width_m)
                ));
            }
            Quantity::Heading if value.abs() > MAX_HEADING_RAD => {
                return beyond("heading", "rad", MAX_HEADING_RAD, "a fixed bound");
            }
            Quantity::YawRate if value.abs() > MAX_YAW_RATE_RAD_S => {
                return beyond("yaw rate", "rad/s", MAX_YAW_RATE_RAD_S, "a fixed bound");
            }
            _ => {}
        }
        Ok(())
    }

    /// Whether every value of `values` keeps the bound of `quantity`: the same test as
    /// [`Bounds::check`] (finite, and inside the quantity's range), as one branch-free pass.
    pub fn accepts_all(&self, quantity: &Quantity, values: &[f64]) -> bool {
        let (lo, hi, lo_open) = match quantity {
            Quantity::Position(extent) => {
                let (lo, hi) = extent.with_margin(self.position_margin_m);
                (lo, hi, false)
            }
            Quantity::Speed => (-self.max_speed_m_s, self.max_speed_m_s, false),
            Quantity::Acceleration => (-self.max_accel_m_s2, self.max_accel_m_s2, false),
            Quantity::Length => (0.0, self.max_length_m, true),
            Quantity::Width => (0.0, self.max_width_m, true),
            Quantity::Heading => (-MAX_HEADING_RAD, MAX_HEADING_RAD, false),
            Quantity::YawRate => (-MAX_YAW_RATE_RAD_S, MAX_YAW_RATE_RAD_S, false),
        };
        let inside = |v: f64| v.is_finite() & (v <= hi) & if lo_open { v > lo } else { v >= lo };
        values.iter().fold(true, |ok, &v| ok & inside(v))
    }

    /// The first value outside its column's bound, scanning row by row (file order) over the
    /// `columns` (name, values of every row, quantity): its row, its column's name and the
    /// message. Every row of every column is checked; the columns must have equal lengths.
    pub fn first_outside<'a>(
        &self,
        columns: &[(&'a str, &[f64], Quantity)],
    ) -> Option<(usize, &'a str, String)> {
        // The common case, every value inside: one tight pass per column. Only a file with a
        // value outside pays the row-by-row search that names the first one.
        if columns
            .iter()
            .all(|(_, values, quantity)| self.accepts_all(quantity, values))
        {
            return None;
        }
        let rows = columns.iter().map(|c| c.1.len()).min().unwrap_or(0);
        (0..rows).find_map(|row| {
            columns.iter().find_map(|(name, values, quantity)| {
                self.check(quantity, values[row])
                    .err()
                    .map(|m| (row, *name, m))
            })
        })
    }
}

impl Default for Bounds {
    fn default() -> Self {
        Bounds::DEFAULT
    }
}

/// What a raw column holds, and so which bound its values keep.
#[derive(Debug, Clone, PartialEq)]
pub enum Quantity {
    /// A position coordinate within a recording's extent (plus the margin).
    Position(Extent),
    /// A speed or a velocity component (m/s).
    Speed,
    /// An acceleration (m/s^2).
    Acceleration,
    /// A vehicle length (m).
    Length,
    /// A vehicle width (m).
    Width,
    /// A heading (rad).
    Heading,
    /// A yaw rate (rad/s).
    YawRate,
}

impl Quantity {
    fn symbol(&self) -> &'static str {
        match self {
            Quantity::Position(_) => "x",
            Quantity::Speed => "v",
            Quantity::Acceleration => "a",
            Quantity::Length | Quantity::Width => "size",
            Quantity::Heading => "psi",
            Quantity::YawRate => "omega",
        }
    }
}

/// The extent of a recording along one axis, before the margin: `lo..hi` m, and what it is.
#[derive(Debug, Clone, PartialEq)]
pub struct Extent {
    /// Lower end (m).
    pub lo: f64,
    /// Upper end (m).
    pub hi: f64,
    /// What the extent is, for messages (`highD's recorded section 0..420 m`).
    pub what: String,
}

impl Extent {
    /// The extent widened by `margin` on both sides.
    pub fn with_margin(&self, margin: f64) -> (f64, f64) {
        (self.lo - margin, self.hi + margin)
    }

    /// highD image x: the recorded section, `0..`[`HIGHD_SECTION_LENGTH_M`].
    pub fn highd_x() -> Extent {
        Extent {
            lo: 0.0,
            hi: HIGHD_SECTION_LENGTH_M,
            what: format!(
                "highD's recorded section 0..{} m",
                show(HIGHD_SECTION_LENGTH_M)
            ),
        }
    }

    /// highD image y of the lane markings themselves: within the image, `0..`
    /// [`HIGHD_SECTION_LENGTH_M`] (no image is wider than the section is long).
    pub fn highd_markings() -> Extent {
        Extent {
            lo: 0.0,
            hi: HIGHD_SECTION_LENGTH_M,
            what: format!("highD's image 0..{} m", show(HIGHD_SECTION_LENGTH_M)),
        }
    }

    /// highD image y of the vehicles: the span of the recording's lane markings (`markings`,
    /// image y, which include the road edges).
    pub fn highd_y(markings: &[f64]) -> Extent {
        let lo = markings.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = markings.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let (lo, hi) = if lo <= hi { (lo, hi) } else { (0.0, 0.0) };
        Extent {
            lo,
            hi,
            what: format!("the recording's lane markings {}..{} m", show(lo), show(hi)),
        }
    }

    /// An SHRP2 event's frame (its ego starts at the origin): `-r..r` with `r` the distance
    /// covered at `max_speed_m_s` over `duration_s`.
    pub fn shrp2_event(event: i64, duration_s: f64, max_speed_m_s: f64) -> Extent {
        let r = max_speed_m_s * duration_s.max(0.0);
        Extent {
            lo: -r,
            hi: r,
            what: format!(
                "event {event}'s extent +-{} m, {} s at the --max-speed of {} m/s from the ego's start",
                show(r),
                show(duration_s),
                show(max_speed_m_s)
            ),
        }
    }
}

impl fmt::Display for Extent {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.what)
    }
}

/// A number for messages: plain where short, scientific where huge or tiny (`1e308`).
pub fn show(v: f64) -> String {
    if v != 0.0 && v.is_finite() && !(1e-3..1e6).contains(&v.abs()) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_one_pass_test_agrees_with_check_value_by_value() {
        let b = Bounds::DEFAULT;
        let quantities = [
            Quantity::Position(Extent::highd_x()),
            Quantity::Speed,
            Quantity::Acceleration,
            Quantity::Length,
            Quantity::Width,
            Quantity::Heading,
            Quantity::YawRate,
        ];
        let mut values = vec![
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            0.0,
            -0.0,
            1e-300,
        ];
        // Every limit, and the values just inside and just outside it.
        for limit in [
            -100.0,
            520.0,
            b.max_speed_m_s,
            b.max_accel_m_s2,
            b.max_length_m,
            b.max_width_m,
            MAX_HEADING_RAD,
            MAX_YAW_RATE_RAD_S,
        ] {
            for v in [limit, -limit] {
                values.extend([v, v.next_up(), v.next_down()]);
            }
        }
        for q in &quantities {
            for &v in &values {
                assert_eq!(b.accepts_all(q, &[v]), b.check(q, v).is_ok(), "{q:?} {v}");
                // Inside a column of accepted values too.
                assert_eq!(
                    b.accepts_all(q, &[1.0, v, 1.0]),
                    b.check(q, v).is_ok(),
                    "{q:?} {v}"
                );
            }
        }
    }

    #[test]
    fn each_bound_refuses_just_beyond_it_and_accepts_at_it() {
        let b = Bounds::DEFAULT;
        let x = Quantity::Position(Extent::highd_x());
        // 0..420 plus 100 on each side.
        assert!(b.check(&x, -100.0).is_ok() && b.check(&x, 520.0).is_ok());
        let e = b.check(&x, 520.5).unwrap_err();
        assert!(e.contains("outside the position bound -100..520 m"), "{e}");
        assert!(e.contains("--position-margin"), "{e}");
        let e = b.check(&x, 1e308).unwrap_err();
        assert!(e.starts_with("1e308 m is outside"), "{e}");
        assert_eq!(
            b.check(&x, f64::NEG_INFINITY).unwrap_err(),
            "-inf is not a finite number"
        );
        for (q, limit, flag) in [
            (Quantity::Speed, 100.0, "--max-speed"),
            (Quantity::Acceleration, 50.0, "--max-accel"),
            (Quantity::Heading, MAX_HEADING_RAD, "fixed"),
            (Quantity::YawRate, MAX_YAW_RATE_RAD_S, "fixed"),
        ] {
            assert!(b.check(&q, limit).is_ok() && b.check(&q, -limit).is_ok());
            let e = b.check(&q, -limit * 1.01).unwrap_err();
            assert!(
                e.contains(&format!("<= {limit}")) && e.contains(flag),
                "{e}"
            );
        }
        let e = b.check(&Quantity::Speed, 1e6).unwrap_err();
        assert_eq!(
            e,
            "1e6 m/s is beyond the speed bound |v| <= 100 m/s (--max-speed)"
        );
        for (q, limit, flag) in [
            (Quantity::Length, 30.0, "--max-length"),
            (Quantity::Width, 5.0, "--max-width"),
        ] {
            assert!(b.check(&q, limit).is_ok() && b.check(&q, 0.01).is_ok());
            assert!(b.check(&q, limit + 0.01).unwrap_err().contains(flag));
            for v in [0.0, -1.0] {
                let e = b.check(&q, v).unwrap_err();
                assert!(e.contains("is not a positive size"), "{e}");
            }
        }
        // A raised flag lets the value through.
        let raised = Bounds {
            max_speed_m_s: 2e6,
            ..b
        };
        assert!(raised.check(&Quantity::Speed, 1e6).is_ok());
    }

    #[test]
    fn the_first_value_outside_is_found_row_by_row() {
        let b = Bounds::DEFAULT;
        let v = [1.0, 2.0, 3.0, 1e6];
        let a = [0.0, 0.0, 60.0, 0.0];
        let columns = [
            ("v", &v[..], Quantity::Speed),
            ("a", &a[..], Quantity::Acceleration),
        ];
        // Row 2's acceleration comes before row 3's speed.
        let (row, column, m) = b.first_outside(&columns).unwrap();
        assert_eq!((row, column), (2, "a"));
        assert!(m.contains("--max-accel"), "{m}");
        assert_eq!(
            b.first_outside(&columns[..1]).map(|f| (f.0, f.1)),
            Some((3, "v"))
        );
        assert!(
            b.first_outside(&[("v", &v[..3], Quantity::Speed)])
                .is_none()
        );
    }

    #[test]
    fn extents_of_each_dataset() {
        let y = Extent::highd_y(&[21.0, 8.51, 28.8, 12.59]);
        assert_eq!((y.lo, y.hi), (8.51, 28.8));
        assert_eq!(y.with_margin(1.0), (7.51, 29.8));
        let e = Extent::shrp2_event(7, 20.0, 100.0);
        assert_eq!((e.lo, e.hi), (-2000.0, 2000.0));
        let b = Bounds::DEFAULT;
        let q = Quantity::Position(e);
        assert!(b.check(&q, -2100.0).is_ok());
        assert!(
            b.check(&q, 2100.5)
                .unwrap_err()
                .contains("event 7's extent")
        );
    }

    #[test]
    fn validation_names_the_flag() {
        assert!(Bounds::DEFAULT.validate().is_ok());
        let zero_margin = Bounds {
            position_margin_m: 0.0,
            ..Bounds::DEFAULT
        };
        assert!(zero_margin.validate().is_ok());
        let bad = Bounds {
            max_width_m: 0.0,
            ..Bounds::DEFAULT
        };
        assert!(bad.validate().unwrap_err().starts_with("--max-width"));
        let bad = Bounds {
            max_speed_m_s: f64::NAN,
            ..Bounds::DEFAULT
        };
        assert!(bad.validate().unwrap_err().starts_with("--max-speed"));
    }

    #[test]
    fn numbers_are_shown_short() {
        assert_eq!(show(1e308), "1e308");
        assert_eq!(show(1e6), "1e6");
        assert_eq!(show(42.5), "42.5");
        assert_eq!(show(0.0), "0");
        assert_eq!(show(-3.0e-7), "-3e-7");
    }
}
