//! Per-step risk: for every agent at every step, the risk it perceives from every other vehicle
//! on the same road at that step within the radius; and the `risk` table (tracks + risk columns).
use crate::risk::{AgentState, Perceived, PerceivedAcc, pair_risk_with};
use crate::{Error, Result};
use arrow::array::{ArrayRef, Float64Array, Int32Array, Int64Array, RecordBatch};
use rayon::prelude::*;
use rhp_schemas::risk::RiskParams;
use rhp_schemas::table::Table;
use std::sync::Arc;

/// The per-step risk of every row of a table, in row order.
#[derive(Debug, Clone, Default)]
pub struct StepRisk {
    /// What each row perceives.
    pub perceived: Vec<Perceived>,
    /// Agent id of each row's most critical neighbour.
    pub critical_id: Vec<Option<i64>>,
}

fn state(t: &Table, r: usize) -> AgentState {
    AgentState {
        x: t.x[r],
        y: t.y[r],
        vx: t.vx[r],
        vy: t.vy[r],
        heading: t.heading[r],
        width: t.width[r],
    }
}

/// Computes the per-step risk of every row: the sum over the other rows of the same recording,
/// road and frame within `radius_m` (Euclidean distance between centres). Parallel over steps.
pub fn step_risk(table: &Table, params: &RiskParams, radius_m: f64) -> StepRisk {
    let (order, groups) = table.step_groups();
    let per_group: Vec<Vec<(u32, Perceived, Option<i64>)>> = groups
        .par_iter()
        .with_min_len(16)
        .map(|g| {
            let rows = &order[g.clone()];
            let mut out = Vec::with_capacity(rows.len());
            for (a, &ri) in rows.iter().enumerate() {
                let ri = ri as usize;
                let i = state(table, ri);
                let base = params.resolve(i.speed(), i.width, 0.0);
                let mut acc = PerceivedAcc::default();
                let mut ids = Vec::new();
                // rows are sorted by x: scan outwards while |dx| <= radius
                let lo = rows[..a].partition_point(|&r| table.x[r as usize] < i.x - radius_m);
                for &rj in rows[lo..].iter() {
                    let rj = rj as usize;
                    if table.x[rj] > i.x + radius_m {
                        break;
                    }
                    if rj == ri {
                        continue;
                    }
                    let j = state(table, rj);
                    if (i.x - j.x).hypot(i.y - j.y) > radius_m {
                        continue;
                    }
                    let mut p = base;
                    p.d_star = params.d_star_width_factor * (i.width + j.width);
                    acc.add(ids.len(), &pair_risk_with(&i, &j, &p));
                    ids.push(table.agent_id[rj]);
                }
                let perceived = acc.finish();
                let critical = perceived.critical.map(|k| ids[k]);
                out.push((ri as u32, perceived, critical));
            }
            out
        })
        .collect();
    let mut result = StepRisk {
        perceived: vec![Perceived::default(); table.len()],
        critical_id: vec![None; table.len()],
    };
    for group in per_group {
        for (r, p, c) in group {
            result.perceived[r as usize] = p;
            result.critical_id[r as usize] = c;
        }
    }
    result
}

/// The `risk` batch: the table's `tracks` columns followed by the risk columns.
pub fn risk_batch(table: &Table, risk: &StepRisk) -> Result<RecordBatch> {
    let schema = rhp_schemas::features::risk_schema();
    let base = table
        .batch
        .as_ref()
        .ok_or_else(|| Error::usage("table without batch".into()))?;
    let n_tracks = rhp_schemas::tracks::tracks().columns.len();
    let mut cols: Vec<ArrayRef> = Vec::with_capacity(schema.fields().len());
    for f in schema.fields().iter().take(n_tracks) {
        cols.push(
            base.column_by_name(f.name())
                .cloned()
                .ok_or_else(|| Error::usage(format!("missing column `{}`", f.name())))?,
        );
    }
    let p = &risk.perceived;
    let f = |g: &dyn Fn(&Perceived) -> f64| -> ArrayRef {
        Arc::new(Float64Array::from(p.iter().map(g).collect::<Vec<f64>>()))
    };
    cols.push(f(&|p| p.subjective));
    cols.push(f(&|p| p.subjective_components.front));
    cols.push(f(&|p| p.subjective_components.rear));
    cols.push(f(&|p| p.subjective_components.left));
    cols.push(f(&|p| p.subjective_components.right));
    cols.push(f(&|p| p.objective));
    cols.push(f(&|p| p.objective_components.front));
    cols.push(f(&|p| p.objective_components.rear));
    cols.push(f(&|p| p.objective_components.left));
    cols.push(f(&|p| p.objective_components.right));
    cols.push(Arc::new(Int64Array::from(risk.critical_id.clone())));
    cols.push(Arc::new(Float64Array::from(
        p.iter().map(|p| p.tca_s).collect::<Vec<_>>(),
    )));
    cols.push(Arc::new(Float64Array::from(
        p.iter().map(|p| p.dca_m).collect::<Vec<_>>(),
    )));
    cols.push(Arc::new(Float64Array::from(
        p.iter().map(|p| p.collision_tca_s).collect::<Vec<_>>(),
    )));
    cols.push(Arc::new(Int32Array::from(
        p.iter().map(|p| p.count as i32).collect::<Vec<_>>(),
    )));
    RecordBatch::try_new(schema, cols)
        .map_err(|source| Error::arrow(format!("{}: risk batch", table.path.display()), source))
}
