//! Per-step risk: for every agent at every step, the risk it perceives from every other vehicle
//! on the same road at that step within the radius; and the `risk` table (tracks + risk columns).
use crate::risk::{AgentState, Perceived, PerceivedAcc, pair_risk_with};
use crate::{Error, Result};
use arrow::array::{Array, ArrayRef, Float64Array, Int32Array, Int64Array, RecordBatch};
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

/// `Ok` when every risk value of `batch` (a [`risk_batch`] of `table`) is finite; otherwise
/// the error naming the recording, the row of the table's file it was computed for and the
/// column. The positions are finite, but huge ones can overflow the field's differences and
/// products.
fn check_finite(table: &Table, batch: &RecordBatch) -> Result<()> {
    let n_tracks = rhp_schemas::tracks::tracks().columns.len();
    let schema = batch.schema();
    for (field, column) in schema.fields().iter().zip(batch.columns()).skip(n_tracks) {
        let Some(values) = column.as_any().downcast_ref::<Float64Array>() else {
            continue;
        };
        let bad = (0..values.len()).find(|&r| values.is_valid(r) && !values.value(r).is_finite());
        if let Some(row) = bad {
            return Err(Error::Input {
                path: table.path.clone(),
                message: format!(
                    "recording `{}`: the risk `{}` of agent {} at frame {} is {}, computed from \
                     row {row} of this file (x {:?}, y {:?}, vx {:?}, vy {:?}) and its neighbours: \
                     refused, not written (an overflow of huge values)",
                    table.recordings[table.rec[row] as usize],
                    field.name(),
                    table.agent_id[row],
                    table.frame[row],
                    values.value(row),
                    table.x[row],
                    table.y[row],
                    table.vx[row],
                    table.vy[row],
                ),
            });
        }
    }
    Ok(())
}

/// The `risk` batch: the table's `tracks` columns followed by the risk columns; a non-finite
/// risk value is an error ([`check_finite`]), never written.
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
    let batch = RecordBatch::try_new(schema, cols)
        .map_err(|source| Error::arrow(format!("{}: risk batch", table.path.display()), source))?;
    check_finite(table, &batch)?;
    Ok(batch)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rhp_schemas::enums::{AgentClass, Dataset};
    use rhp_schemas::tracks::TrackRows;

    /// Two cars of recording `07` at frame 11, 10 m apart.
    fn table() -> Table {
        let mut t = TrackRows::default();
        for (id, x) in [(1, 0.0), (2, 10.0)] {
            t.dataset.push(Dataset::HighD);
            t.recording.push("07".into());
            t.agent_id.push(id);
            t.is_ego.push(false);
            t.frame.push(11);
            t.t.push(0.4);
            t.road.push(1);
            t.x.push(x);
            t.y.push(0.0);
            t.vx.push(20.0);
            t.vy.push(0.0);
            t.ax.push(0.0);
            t.ay.push(0.0);
            t.heading.push(0.0);
            t.length.push(4.5);
            t.width.push(2.0);
            t.class.push(AgentClass::Car);
            t.lane_id.push(Some(2));
            for n in &mut t.neighbours {
                n.push(None);
            }
            t.in_event.push(None);
            t.length_is_default.push(false);
        }
        Table::from_batch(std::path::Path::new("t.parquet"), t.to_batch().unwrap()).unwrap()
    }

    #[test]
    fn a_non_finite_risk_is_refused_naming_the_recording_and_the_row() {
        let t = table();
        let mut risk = step_risk(&t, &RiskParams::default(), 60.0);
        assert!(risk_batch(&t, &risk).is_ok());
        // An overflow of the field (as huge finite inputs can give) in row 1's objective risk,
        // and a NaN distance at closest approach (a nullable column).
        for (set, column, value) in [
            (
                (|p: &mut Perceived| p.objective = f64::INFINITY) as fn(&mut Perceived),
                "ro_total",
                "inf",
            ),
            (|p: &mut Perceived| p.dca_m = Some(f64::NAN), "dca_m", "NaN"),
        ] {
            let mut bad = risk.clone();
            set(&mut bad.perceived[1]);
            let e = risk_batch(&t, &bad).unwrap_err().to_string();
            let want = format!(
                "t.parquet: recording `07`: the risk `{column}` of agent 2 at frame 11 is {value}, computed from row 1 of this file"
            );
            assert!(e.starts_with(&want), "{e}");
        }
        // A null is not a refusal.
        risk.perceived[1].dca_m = None;
        assert!(risk_batch(&t, &risk).is_ok());
    }
}
