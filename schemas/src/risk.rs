//! The parameters of the risk potential field (METHOD.md, "Risk potential field"), one type
//! with one set of defaults for every stage: [`RiskParams`], the dataset-level form (the ego
//! speed enters `gx` and `bx` through cubic polynomials) that `rhp-features --risk-params`
//! reads and records in the windows' `rhp.config`; [`FieldParams`], the eight scalars of one
//! pair, which are also the initial values of the model's learnable field.
//!
//! ```
//! use rhp_schemas::risk::RiskParams;
//! let p = RiskParams::default();
//! assert!(p.validate().is_ok());
//! // At 0 m/s gx is the polynomial's constant term; two 2 m wide vehicles: d* = 2 m.
//! let f = p.resolve(0.0, 2.0, 2.0);
//! assert_eq!(f.gx, p.gx_poly[0]);
//! assert_eq!(f.d_star, 2.0);
//! ```
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Relative speeds below this squared value (m^2/s^2) count as no relative motion.
pub const MIN_REL_SPEED_SQ: f64 = 1e-6;

/// Parameters of both fields. `gx` and `bx` depend on the ego speed `v` (m/s) through cubic
/// polynomials; the rest are constants. Loadable from JSON or TOML; every field is optional in
/// a file (missing ones keep the default); unknown fields are errors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RiskParams {
    /// Coefficients `[c0, c1, c2, c3]` of `gx(v) = c0 + c1 v + c2 v^2 + c3 v^3` (m, with v in m/s).
    pub gx_poly: [f64; 4],
    /// Coefficients `[c0, c1, c2, c3]` of the longitudinal exponent `bx(v)` (unitless).
    pub bx_poly: [f64; 4],
    /// Lateral scale `gy` (m).
    pub gy_m: f64,
    /// Lateral exponent `by`.
    pub by: f64,
    /// Time scale `t*` of the objective field (s).
    pub t_star_s: f64,
    /// Time exponent `bt`.
    pub bt: f64,
    /// Distance exponent `bp`.
    pub bp: f64,
    /// `d* = d_star_width_factor * (width_i + width_j)` (the default 0.5 is METHOD.md's mean width).
    pub d_star_width_factor: f64,
    /// The ego speed fed to `gx(v)` and `bx(v)` is clamped to `[0, max_speed_mps]` (m/s); the
    /// polynomials are checked to stay in range over this interval.
    pub max_speed_mps: f64,
}

impl Default for RiskParams {
    fn default() -> Self {
        RiskParams {
            gx_poly: [1.2925, 1.0621, -3.7051e-2, 5.1053e-4],
            bx_poly: [3.2589, 9.6673e-3, -1.4834e-3, 2.2214e-5],
            gy_m: 1.4310,
            by: 4.9956,
            t_star_s: 7.5,
            bt: 2.0,
            bp: 10.0,
            d_star_width_factor: 0.5,
            max_speed_mps: 70.0,
        }
    }
}

/// The eight field parameters resolved for one pair (the ego speed and both widths applied):
/// the scalar form the model's learnable field uses (its initial values, in a run's
/// `config.json` under `risk`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FieldParams {
    /// Longitudinal scale (m), > 0.
    pub gx: f64,
    /// Lateral scale (m), > 0.
    pub gy: f64,
    /// Longitudinal exponent, >= 2.
    pub bx: f64,
    /// Lateral exponent, >= 2.
    pub by: f64,
    /// Distance scale d* (m), > 0.
    pub d_star: f64,
    /// Time scale t* (s), > 0.
    pub t_star: f64,
    /// Distance exponent, >= 2.
    pub bp: f64,
    /// Time exponent, >= 2.
    pub bt: f64,
}

fn poly(c: &[f64; 4], v: f64) -> f64 {
    ((c[3] * v + c[2]) * v + c[1]) * v + c[0]
}

/// Minimum of a cubic polynomial on `[0, hi]`: at an end or at a root of its derivative.
fn poly_min(c: &[f64; 4], hi: f64) -> f64 {
    let mut candidates = vec![0.0, hi];
    // derivative: 3 c3 v^2 + 2 c2 v + c1
    let (a, b, k) = (3.0 * c[3], 2.0 * c[2], c[1]);
    if a.abs() > 0.0 {
        let disc = b * b - 4.0 * a * k;
        if disc >= 0.0 {
            candidates.push((-b + disc.sqrt()) / (2.0 * a));
            candidates.push((-b - disc.sqrt()) / (2.0 * a));
        }
    } else if b.abs() > 0.0 {
        candidates.push(-k / b);
    }
    candidates
        .into_iter()
        .filter(|v| (0.0..=hi).contains(v))
        .map(|v| poly(c, v))
        .fold(f64::INFINITY, f64::min)
}

impl RiskParams {
    /// Checks every value: scales (`gx` over the speed range, `gy`, `t*`, the d* factor, the
    /// speed range) > 0, exponents (`bx` over the speed range, `by`, `bt`, `bp`) >= 2, all finite.
    pub fn validate(&self) -> Result<()> {
        let bad = |what: &str, v: f64, want: &str| {
            Err(Error::Usage(format!(
                "risk parameter `{what}` is {v}, expected {want}"
            )))
        };
        let all = self.gx_poly.iter().chain(&self.bx_poly).chain([
            &self.gy_m,
            &self.by,
            &self.t_star_s,
            &self.bt,
            &self.bp,
            &self.d_star_width_factor,
            &self.max_speed_mps,
        ]);
        if let Some(v) = all.into_iter().find(|v| !v.is_finite()) {
            return bad("(some value)", *v, "a finite number");
        }
        if self.max_speed_mps <= 0.0 {
            return bad("max_speed_mps", self.max_speed_mps, "> 0");
        }
        let gx_min = poly_min(&self.gx_poly, self.max_speed_mps);
        if gx_min <= 0.0 {
            return bad(
                "gx_poly",
                gx_min,
                "gx(v) > 0 for every v in [0, max_speed_mps] (that is its minimum)",
            );
        }
        let bx_min = poly_min(&self.bx_poly, self.max_speed_mps);
        if bx_min < 2.0 {
            return bad(
                "bx_poly",
                bx_min,
                "bx(v) >= 2 for every v in [0, max_speed_mps] (that is its minimum)",
            );
        }
        for (name, v) in [
            ("gy_m", self.gy_m),
            ("t_star_s", self.t_star_s),
            ("d_star_width_factor", self.d_star_width_factor),
        ] {
            if v <= 0.0 {
                return bad(name, v, "> 0");
            }
        }
        for (name, v) in [("by", self.by), ("bt", self.bt), ("bp", self.bp)] {
            if v < 2.0 {
                return bad(name, v, ">= 2");
            }
        }
        Ok(())
    }

    /// Loads and validates a parameter file: `.toml` as TOML, anything else as JSON.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let is_toml = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("toml"));
        let params: RiskParams = if is_toml {
            toml::from_str(&text).map_err(|e| Error::Usage(format!("{}: {e}", path.display())))?
        } else {
            serde_json::from_str(&text)
                .map_err(|e| Error::Usage(format!("{}: {e}", path.display())))?
        };
        params
            .validate()
            .map_err(|e| Error::Usage(format!("{}: {e}", path.display())))?;
        Ok(params)
    }

    /// `gx(v)` (m) at ego speed `v` (m/s), with `v` clamped to `[0, max_speed_mps]`.
    pub fn gx(&self, v: f64) -> f64 {
        poly(&self.gx_poly, v.clamp(0.0, self.max_speed_mps))
    }

    /// `bx(v)` at ego speed `v` (m/s), with `v` clamped to `[0, max_speed_mps]`.
    pub fn bx(&self, v: f64) -> f64 {
        poly(&self.bx_poly, v.clamp(0.0, self.max_speed_mps))
    }

    /// The field parameters of a pair: ego speed (m/s) and the two widths (m).
    pub fn resolve(&self, ego_speed: f64, width_i: f64, width_j: f64) -> FieldParams {
        FieldParams {
            gx: self.gx(ego_speed),
            gy: self.gy_m,
            bx: self.bx(ego_speed),
            by: self.by,
            d_star: self.d_star_width_factor * (width_i + width_j),
            t_star: self.t_star_s,
            bp: self.bp,
            bt: self.bt,
        }
    }
}

impl FieldParams {
    /// Names of the eight parameters in storage order (the order of [`Self::values`], and of
    /// the model's raw parameter tensor).
    pub const NAMES: [&'static str; 8] = ["gx", "gy", "bx", "by", "bp", "bt", "d_star", "t_star"];
    /// The bound of each parameter in storage order: the scales (`gx`, `gy`, `d*`, `t*`) must
    /// be above 0, the exponents (`bx`, `by`, `bp`, `bt`) at least 2.
    pub const LOWER_BOUNDS: [f64; 8] = [0.0, 0.0, 2.0, 2.0, 2.0, 2.0, 0.0, 0.0];

    /// The eight values in storage order ([`Self::NAMES`]).
    pub fn values(&self) -> [f64; 8] {
        [
            self.gx,
            self.gy,
            self.bx,
            self.by,
            self.bp,
            self.bt,
            self.d_star,
            self.t_star,
        ]
    }

    /// The METHOD.md defaults resolved at a typical ego speed `speed_mps` (m/s) and for two
    /// vehicles of a typical width `width_m` (m).
    pub fn defaults_at(speed_mps: f64, width_m: f64) -> Self {
        RiskParams::default().resolve(speed_mps, width_m, width_m)
    }

    /// Checks that every value is finite and in range: `gx`, `gy`, `d*`, `t*` > 0, the four
    /// exponents >= 2.
    pub fn validate(&self) -> Result<()> {
        for ((name, v), lo) in Self::NAMES
            .iter()
            .zip(self.values())
            .zip(Self::LOWER_BOUNDS)
        {
            // A bound of 0 is exclusive (a scale), the exponents' bound of 2 inclusive.
            let exponent = lo > 0.0;
            let ok = v.is_finite() && if exponent { v >= lo } else { v > 0.0 };
            if !ok {
                let bound = if exponent { ">= 2" } else { "> 0" };
                return Err(Error::Usage(format!(
                    "risk parameter {name} = {v} must be finite and {bound}"
                )));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_defaults_validate_and_resolve_by_hand() {
        let p = RiskParams::default();
        p.validate().unwrap();
        let v = 30.0;
        let gx = 1.2925 + 1.0621 * v - 3.7051e-2 * v * v + 5.1053e-4 * v * v * v;
        let f = p.resolve(v, 1.8, 2.0);
        assert!((f.gx - gx).abs() < 1e-12, "{} vs {gx}", f.gx);
        assert!((f.d_star - 0.5 * 3.8).abs() < 1e-12);
        // Speeds past the range are clamped.
        assert_eq!(p.gx(1e3), p.gx(p.max_speed_mps));
        f.validate().unwrap();
    }

    #[test]
    fn out_of_range_values_are_refused_by_name() {
        let p = RiskParams {
            by: 1.5,
            ..RiskParams::default()
        };
        assert!(p.validate().unwrap_err().to_string().contains("`by`"));
        let mut f = FieldParams::defaults_at(30.0, 1.9);
        f.d_star = 0.0;
        assert!(f.validate().unwrap_err().to_string().contains("d_star"));
        f.d_star = 1.0;
        f.bt = f64::NAN;
        assert!(f.validate().unwrap_err().to_string().contains("bt"));
    }
}
