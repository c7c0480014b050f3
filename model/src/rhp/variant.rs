//! The ablations of METHOD.md (A to H, RHP, I to III) as one configuration value.
use burn::config::Config;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// An ablation variant; every one shares the model code and differs only in which parts run.
///
/// | name | coarse endpoints | endpoint risk | RHP query |
/// |---|---|---|---|
/// | A | no | none | - |
/// | B | yes | none | - |
/// | C | yes | R_5 only | - (fed straight to the decoder) |
/// | D | yes | R_1..5 | - (all fed straight to the decoder) |
/// | E | yes | R_1..5 | a learned query |
/// | F | yes | R_1..5 | mean(R_1..5) |
/// | G | yes | R_1..5 | R_5 |
/// | H | yes | R_1..5 | R_3 |
/// | RHP | yes | R_1..5 | R_1 |
/// | I | no | none (risk-free baseline; the same network as A) | - |
/// | II | no | from constant-velocity extrapolation | R_1 |
/// | III | no | from ground-truth futures (leaks the future) | R_1 |
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Variant {
    /// No coarse endpoints, no risk.
    A,
    /// Coarse endpoints, no risk.
    B,
    /// Coarse endpoints, the 5-second risk fed straight to the decoder.
    C,
    /// Coarse endpoints, all horizon risks fed straight to the decoder.
    D,
    /// Horizon attention with a learned query.
    E,
    /// Horizon attention queried by the mean over horizons.
    F,
    /// Horizon attention queried by the 5-second risk.
    G,
    /// Horizon attention queried by the 3-second risk.
    H,
    /// The full model: horizon attention queried by the 1-second risk.
    Rhp,
    /// Risk-free baseline without coarse endpoints (the same network as A).
    I,
    /// Risk from constant-velocity extrapolation of the neighbours, 1-second query.
    II,
    /// Risk from the neighbours' ground-truth futures (an upper bound only), 1-second query.
    III,
}

/// Where the neighbour endpoints of the endpoint risk come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RiskSource {
    /// No endpoint risk (no profiler).
    None,
    /// The coarse-endpoint head.
    Predicted,
    /// Constant-velocity extrapolation of each neighbour's state at t0.
    ConstantVelocity,
    /// The neighbours' ground-truth states at the horizon ends.
    GroundTruth,
}

/// How the risk embeddings reach the decoder.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum RiskQuery {
    /// All J x 5 embeddings fed straight to the decoder (D).
    Direct,
    /// Only the 5-second embedding of each intention (C).
    LastOnly,
    /// Horizon attention with a learned query (E).
    Learned,
    /// Horizon attention queried by the mean embedding (F).
    Mean,
    /// Horizon attention queried by the embedding of horizon k (0-based: 0 = 1 s).
    Horizon(usize),
}

impl Variant {
    /// Every variant, in the table's order.
    pub const ALL: [Variant; 12] = [
        Variant::A,
        Variant::B,
        Variant::C,
        Variant::D,
        Variant::E,
        Variant::F,
        Variant::G,
        Variant::H,
        Variant::Rhp,
        Variant::I,
        Variant::II,
        Variant::III,
    ];

    /// Whether the coarse-endpoint head runs (and its loss counts).
    pub fn coarse_endpoints(self) -> bool {
        matches!(
            self,
            Variant::B
                | Variant::C
                | Variant::D
                | Variant::E
                | Variant::F
                | Variant::G
                | Variant::H
                | Variant::Rhp
        )
    }

    /// Source of the neighbour endpoints in the endpoint risk.
    pub fn risk_source(self) -> RiskSource {
        match self {
            Variant::A | Variant::B | Variant::I => RiskSource::None,
            Variant::II => RiskSource::ConstantVelocity,
            Variant::III => RiskSource::GroundTruth,
            _ => RiskSource::Predicted,
        }
    }

    /// The query of the horizon attention (meaningful where there is endpoint risk).
    pub fn query(self) -> RiskQuery {
        match self {
            Variant::C => RiskQuery::LastOnly,
            Variant::D => RiskQuery::Direct,
            Variant::E => RiskQuery::Learned,
            Variant::F => RiskQuery::Mean,
            Variant::G => RiskQuery::Horizon(4),
            Variant::H => RiskQuery::Horizon(2),
            _ => RiskQuery::Horizon(0),
        }
    }

    /// The name used on the command line and in files.
    pub fn name(self) -> &'static str {
        match self {
            Variant::A => "a",
            Variant::B => "b",
            Variant::C => "c",
            Variant::D => "d",
            Variant::E => "e",
            Variant::F => "f",
            Variant::G => "g",
            Variant::H => "h",
            Variant::Rhp => "rhp",
            Variant::I => "i",
            Variant::II => "ii",
            Variant::III => "iii",
        }
    }
}

impl fmt::Display for Variant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Variant {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let lower = s.to_ascii_lowercase();
        Variant::ALL
            .into_iter()
            .find(|v| v.name() == lower)
            .ok_or_else(|| {
                format!("unknown variant `{s}` (expected one of a, b, c, d, e, f, g, h, rhp, i, ii, iii)")
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_table_holds() {
        for v in Variant::ALL {
            assert_eq!(v.name().parse::<Variant>().unwrap(), v);
            let json = serde_json::to_string(&v).unwrap();
            assert_eq!(json, format!("\"{}\"", v.name()));
        }
        assert!("x".parse::<Variant>().is_err());
        assert_eq!("RHP".parse::<Variant>().unwrap(), Variant::Rhp);
        // The table: coarse endpoints for B..H and RHP only.
        let coarse: Vec<_> = Variant::ALL
            .into_iter()
            .filter(|v| v.coarse_endpoints())
            .collect();
        assert_eq!(coarse.len(), 8);
        assert!(!Variant::A.coarse_endpoints() && !Variant::II.coarse_endpoints());
        assert_eq!(Variant::C.query(), RiskQuery::LastOnly);
        assert_eq!(Variant::H.query(), RiskQuery::Horizon(2));
        assert_eq!(Variant::G.query(), RiskQuery::Horizon(4));
        assert_eq!(Variant::III.risk_source(), RiskSource::GroundTruth);
        assert_eq!(Variant::B.risk_source(), RiskSource::None);
    }
}
