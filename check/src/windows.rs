//! The invariants of a `windows` file, as `rhp_schemas::features` documents its columns:
//! - every value finite (keys, origin, heading and every tensor);
//! - `nbr_hist_mask` and `nbr_endpoints_mask` hold only 0 and 1; where a mask is 0 the masked
//!   values (`nbr_hist` steps, `nbr_endpoints` states) are all zero, where it is 1 the step's
//!   `valid` feature is 1;
//! - `0 <= num_neighbours <= N`; the filled slots come first: `nbr_ids` is not -1 exactly for
//!   the slots below `num_neighbours`, distinct and not the ego; an empty slot has no mask set,
//!   class and lane -1, length and width 0; a filled slot has its row at t0 (the last history
//!   step), since neighbours are chosen at t0;
//! - the ego: its history is complete (`valid` 1 at every step) and its last step (t0) is the
//!   origin of the agent frame (x = y = 0); its class is a vehicle class and its size positive;
//!   the closest-approach features lie in [0, cap];
//! - `split`, `scenario` and `dataset` are values of their enumerations.
use arrow::array::{
    Array, AsArray, BooleanArray, FixedSizeListArray, Float64Array, Int32Array, RecordBatch,
};
use arrow::datatypes::{Float32Type, Int64Type};
use rhp_schemas::enums::{Dataset, Scenario, Split};
use rhp_schemas::features::{
    DCA_CAP_M, FUTURE_STEPS, HISTORY_STEPS, HORIZON_STEPS, MISSING_ID, STEP_FEATURES, TCA_CAP_S,
    step_feature_index,
};
use std::str::FromStr;

/// The values of row `r` of a fixed-size list column of f32.
fn row_values(list: &FixedSizeListArray, r: usize) -> &[f32] {
    let values = list.values().as_primitive::<Float32Type>().values();
    let len = list.value_length() as usize;
    let at = list.value_offset_at(r);
    values.get(at..at + len).unwrap_or(&[])
}

/// Checks one batch of a `windows` file with `n` neighbour slots; `first_row` is the file row of
/// the batch's first row. Every violation is pushed to `out` as `row R: what`.
pub fn check_batch(batch: &RecordBatch, n: usize, first_row: u64, out: &mut Vec<String>) {
    let f = STEP_FEATURES.len();
    let (h, e) = (HISTORY_STEPS, HORIZON_STEPS.len());
    let idx = |name: &str| step_feature_index(name).unwrap_or(0);
    let (ix, iy, ivalid, itca, idca, iclass) = (
        idx("x"),
        idx("y"),
        idx("valid"),
        idx("tca_s"),
        idx("dca_m"),
        idx("class"),
    );
    let list = |name: &str| {
        batch
            .column_by_name(name)
            .and_then(|c| c.as_fixed_size_list_opt())
    };
    let string = |name: &str| {
        batch.column_by_name(name).and_then(|c| {
            arrow::compute::cast(c, &arrow::datatypes::DataType::Utf8)
                .ok()
                .map(|a| a.as_string::<i32>().clone())
        })
    };
    let tensors = [
        "ego_hist",
        "nbr_hist",
        "nbr_hist_mask",
        "ego_future",
        "nbr_endpoints",
        "nbr_endpoints_mask",
        "classes",
        "lane_ids",
        "lengths",
        "widths",
    ];
    let Some(t) = tensors
        .iter()
        .map(|name| list(name))
        .collect::<Option<Vec<&FixedSizeListArray>>>()
    else {
        out.push("a tensor column is missing or not a fixed-size list".into());
        return;
    };
    let [
        ego_hist,
        nbr_hist,
        hist_mask,
        ego_future,
        nbr_end,
        end_mask,
        classes,
        lanes,
        lengths,
        widths,
    ] = t.as_slice()
    else {
        return;
    };
    let ids = list("nbr_ids");
    let num = batch
        .column_by_name("num_neighbours")
        .and_then(|c| c.as_any().downcast_ref::<Int32Array>());
    let ego_id = batch
        .column_by_name("ego_id")
        .and_then(|c| c.as_primitive_opt::<Int64Type>());
    let (Some(ids), Some(num), Some(ego_id)) = (ids, num, ego_id) else {
        out.push("`nbr_ids`, `num_neighbours` or `ego_id` is missing or mistyped".into());
        return;
    };
    let id_values = ids.values().as_primitive::<Int64Type>().values();
    let floats: Vec<(&str, &Float64Array)> = ["t0_s", "origin_x", "origin_y", "heading"]
        .iter()
        .filter_map(|name| {
            batch
                .column_by_name(name)
                .and_then(|c| c.as_any().downcast_ref::<Float64Array>())
                .map(|a| (*name, a))
        })
        .collect();
    let enums: Vec<(&str, Option<arrow::array::StringArray>)> = ["split", "scenario", "dataset"]
        .iter()
        .map(|name| (*name, string(name)))
        .collect();
    let bools: Vec<Option<&BooleanArray>> = ["collision_in_5s", "collision_in_10s"]
        .iter()
        .map(|name| {
            batch
                .column_by_name(name)
                .and_then(|c| c.as_any().downcast_ref::<BooleanArray>())
        })
        .collect();
    for r in 0..batch.num_rows() {
        let row = first_row + r as u64;
        let mut bad = |what: String| out.push(format!("row {row}: {what}"));
        for (name, a) in &floats {
            if !a.value(r).is_finite() {
                bad(format!("`{name}` is {}", a.value(r)));
            }
        }
        for (name, col) in &enums {
            let Some(col) = col else { continue };
            let v = col.value(r);
            let ok = match *name {
                "split" => Split::from_str(v).is_ok(),
                "scenario" => Scenario::from_str(v).is_ok(),
                _ => Dataset::from_str(v).is_ok(),
            };
            if !ok {
                bad(format!("`{name}` is `{v}`, not a known value"));
            }
        }
        if let (Some(c5), Some(c10)) = (bools[0], bools[1])
            && c5.value(r)
            && !c10.value(r)
        {
            bad("`collision_in_5s` is set but `collision_in_10s` is not".into());
        }
        for (name, list) in tensors.iter().zip(t.iter()) {
            if let Some(p) = row_values(list, r).iter().position(|v| !v.is_finite()) {
                bad(format!("`{name}`[{p}] is {}", row_values(list, r)[p]));
            }
        }
        let eh = row_values(ego_hist, r);
        let nh = row_values(nbr_hist, r);
        let hm = row_values(hist_mask, r);
        let nf = row_values(nbr_end, r);
        let em = row_values(end_mask, r);
        let cl = row_values(classes, r);
        let ln = row_values(lanes, r);
        let lg = row_values(lengths, r);
        let wd = row_values(widths, r);
        let sizes_ok = eh.len() == h * f
            && nh.len() == n * h * f
            && hm.len() == n * h
            && nf.len() == n * e * 4
            && em.len() == n * e
            && cl.len() == n + 1
            && ln.len() == n + 1
            && lg.len() == n + 1
            && wd.len() == n + 1
            && row_values(ego_future, r).len() == FUTURE_STEPS * 4;
        if !sizes_ok {
            bad(format!("tensor lengths do not match N = {n}"));
            continue;
        }
        // The ego.
        let last = (h - 1) * f;
        if eh[last + ix] != 0.0 || eh[last + iy] != 0.0 {
            bad(format!(
                "the ego's last history step (t0) is at ({}, {}), not at the agent-frame origin",
                eh[last + ix],
                eh[last + iy]
            ));
        }
        if let Some(s) = (0..h).find(|s| eh[s * f + ivalid] != 1.0) {
            bad(format!("the ego's history step {s} is not valid"));
        }
        for s in 0..h {
            let (tca, dca) = (eh[s * f + itca], eh[s * f + idca]);
            if !(0.0..=TCA_CAP_S as f32).contains(&tca) || !(0.0..=DCA_CAP_M as f32).contains(&dca)
            {
                bad(format!(
                    "the ego's step {s} has tca_s {tca} / dca_m {dca} outside [0, {TCA_CAP_S}] / [0, {DCA_CAP_M}]"
                ));
                break;
            }
        }
        if !(0.0..=2.0).contains(&cl[0]) || cl[0].fract() != 0.0 || eh[last + iclass] != cl[0] {
            bad(format!(
                "the ego's class is {} (history {}), expected 0, 1 or 2",
                cl[0],
                eh[last + iclass]
            ));
        }
        if !(lg[0] > 0.0 && wd[0] > 0.0) {
            bad(format!("the ego's size is {} x {} m", lg[0], wd[0]));
        }
        // Masks and masked values.
        if let Some(p) = hm.iter().chain(em).position(|&m| m != 0.0 && m != 1.0) {
            bad(format!(
                "a mask holds {}, not 0 or 1",
                hm.iter().chain(em).nth(p).copied().unwrap_or(0.0)
            ));
        }
        for k in 0..n * h {
            let step = &nh[k * f..(k + 1) * f];
            if hm[k] == 0.0 && step.iter().any(|&v| v != 0.0) {
                bad(format!(
                    "`nbr_hist` slot {} step {} is masked out but not zero",
                    k / h,
                    k % h
                ));
            } else if hm[k] == 1.0 && step[ivalid] != 1.0 {
                bad(format!(
                    "`nbr_hist` slot {} step {} is masked in but its `valid` is {}",
                    k / h,
                    k % h,
                    step[ivalid]
                ));
            }
        }
        for k in 0..n * e {
            if em[k] == 0.0 && nf[k * 4..(k + 1) * 4].iter().any(|&v| v != 0.0) {
                bad(format!(
                    "`nbr_endpoints` slot {} horizon {} is masked out but not zero",
                    k / e,
                    k % e
                ));
            }
        }
        // Slots.
        let filled = num.value(r);
        if filled < 0 || filled as usize > n {
            bad(format!("`num_neighbours` is {filled}, outside 0..={n}"));
            continue;
        }
        let filled = filled as usize;
        let at = ids.value_offset_at(r);
        let slot_ids = id_values.get(at..at + n).unwrap_or(&[]);
        if slot_ids.len() != n {
            bad("`nbr_ids` has the wrong length".into());
            continue;
        }
        for (slot, &id) in slot_ids.iter().enumerate() {
            if slot < filled {
                if id == MISSING_ID {
                    bad(format!(
                        "slot {slot} is -1 but `num_neighbours` is {filled} (filled slots come first)"
                    ));
                } else if id == ego_id.value(r) {
                    bad(format!("slot {slot} holds the ego itself ({id})"));
                } else if slot_ids[..slot].contains(&id) {
                    bad(format!("slot {slot} repeats neighbour {id}"));
                }
                if hm[slot * h + h - 1] != 1.0 {
                    bad(format!("filled slot {slot} has no row at t0"));
                }
            } else {
                if id != MISSING_ID {
                    bad(format!(
                        "slot {slot} holds id {id} beyond `num_neighbours` {filled} (empty slots are -1)"
                    ));
                }
                let masked = hm[slot * h..(slot + 1) * h]
                    .iter()
                    .chain(&em[slot * e..(slot + 1) * e])
                    .any(|&m| m != 0.0);
                let padded = cl[slot + 1] == MISSING_ID as f32
                    && ln[slot + 1] == MISSING_ID as f32
                    && lg[slot + 1] == 0.0
                    && wd[slot + 1] == 0.0;
                if masked || !padded {
                    bad(format!(
                        "empty slot {slot} has masks set or a class, lane or size (not padding)"
                    ));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use arrow::array::{ArrayRef, Float32Array, Int64Array, StringArray};
    use arrow::datatypes::{DataType, Field};
    use rhp_schemas::features::windows_schema;
    use std::sync::Arc;

    const N: usize = 2;

    /// One window built by hand: the ego at the origin at t0 with a complete history, slot 0
    /// filled (seen at every step and horizon), slot 1 empty.
    struct W {
        ego_hist: Vec<f32>,
        nbr_hist: Vec<f32>,
        hist_mask: Vec<f32>,
        ego_future: Vec<f32>,
        nbr_end: Vec<f32>,
        end_mask: Vec<f32>,
        classes: Vec<f32>,
        lanes: Vec<f32>,
        lengths: Vec<f32>,
        widths: Vec<f32>,
        ids: Vec<i64>,
        num: i32,
        split: &'static str,
    }

    fn valid() -> W {
        let f = STEP_FEATURES.len();
        let (h, e) = (HISTORY_STEPS, HORIZON_STEPS.len());
        let step = |x: f32| {
            let mut v = vec![0f32; f];
            v[0] = x;
            v[step_feature_index("tca_s").unwrap()] = TCA_CAP_S as f32;
            v[step_feature_index("dca_m").unwrap()] = DCA_CAP_M as f32;
            v[step_feature_index("valid").unwrap()] = 1.0;
            v
        };
        let ego_hist: Vec<f32> = (0..h)
            .flat_map(|s| step(-(h as f32 - 1.0 - s as f32)))
            .collect();
        let mut nbr_hist: Vec<f32> = (0..h).flat_map(|s| step(10.0 + s as f32)).collect();
        nbr_hist.extend(vec![0f32; h * f]);
        let mut hist_mask = vec![1f32; h];
        hist_mask.extend(vec![0f32; h]);
        let mut nbr_end: Vec<f32> = (0..e)
            .flat_map(|q| [20.0 + q as f32, 0.0, 5.0, 0.0])
            .collect();
        nbr_end.extend(vec![0f32; e * 4]);
        let mut end_mask = vec![1f32; e];
        end_mask.extend(vec![0f32; e]);
        W {
            ego_hist,
            nbr_hist,
            hist_mask,
            ego_future: vec![1f32; FUTURE_STEPS * 4],
            nbr_end,
            end_mask,
            classes: vec![0.0, 1.0, -1.0],
            lanes: vec![2.0, 3.0, -1.0],
            lengths: vec![4.5, 12.0, 0.0],
            widths: vec![1.8, 2.5, 0.0],
            ids: vec![7, -1],
            num: 1,
            split: "train",
        }
    }

    fn batch(w: &W) -> RecordBatch {
        let schema = windows_schema(N);
        let fsl = |v: &[f32]| -> ArrayRef {
            let item = Arc::new(Field::new("item", DataType::Float32, false));
            Arc::new(
                FixedSizeListArray::try_new(
                    item,
                    v.len() as i32,
                    Arc::new(Float32Array::from(v.to_vec())),
                    None,
                )
                .unwrap(),
            )
        };
        let s = |v: &str| -> ArrayRef { Arc::new(StringArray::from(vec![v])) };
        let f64s = |v: f64| -> ArrayRef { Arc::new(Float64Array::from(vec![v])) };
        let ids: ArrayRef = Arc::new(
            FixedSizeListArray::try_new(
                Arc::new(Field::new("item", DataType::Int64, false)),
                N as i32,
                Arc::new(Int64Array::from(w.ids.clone())),
                None,
            )
            .unwrap(),
        );
        let cols: Vec<ArrayRef> = vec![
            s("highD"),
            s("01"),
            Arc::new(Int64Array::from(vec![1])),
            Arc::new(Int64Array::from(vec![76])),
            f64s(3.0),
            Arc::new(Int32Array::from(vec![1])),
            f64s(100.0),
            f64s(-5.0),
            f64s(0.01),
            s(w.split),
            s("unlabelled"),
            Arc::new(BooleanArray::from(vec![false])),
            Arc::new(BooleanArray::from(vec![false])),
            Arc::new(Int32Array::from(vec![w.num])),
            ids,
            fsl(&w.ego_hist),
            fsl(&w.nbr_hist),
            fsl(&w.hist_mask),
            fsl(&w.ego_future),
            fsl(&w.nbr_end),
            fsl(&w.end_mask),
            fsl(&w.classes),
            fsl(&w.lanes),
            fsl(&w.lengths),
            fsl(&w.widths),
        ];
        RecordBatch::try_new(schema, cols).unwrap()
    }

    fn problems(w: &W) -> Vec<String> {
        let mut out = Vec::new();
        check_batch(&batch(w), N, 40, &mut out);
        out
    }

    #[test]
    fn a_valid_window_passes() {
        assert_eq!(problems(&valid()), Vec::<String>::new());
    }

    #[test]
    fn each_broken_invariant_is_reported_with_its_row() {
        let f = STEP_FEATURES.len();
        let h = HISTORY_STEPS;
        type Breaker = Box<dyn Fn(&mut W)>;
        let cases: Vec<(&str, Breaker)> = vec![
            ("not 0 or 1", Box::new(|w| w.hist_mask[3] = 0.5)),
            (
                "masked out but not zero",
                Box::new(move |w| w.nbr_hist[(h + 2) * f + 1] = 0.25),
            ),
            (
                "`nbr_endpoints` slot 1 horizon 0 is masked out",
                Box::new(|w| w.nbr_end[HORIZON_STEPS.len() * 4] = 1.0),
            ),
            ("holds id 9 beyond", Box::new(|w| w.ids[1] = 9)),
            ("slot 0 is -1", Box::new(|w| w.ids[0] = -1)),
            ("`num_neighbours` is 3", Box::new(|w| w.num = 3)),
            ("the ego itself", Box::new(|w| w.ids[0] = 1)),
            ("`split` is `training`", Box::new(|w| w.split = "training")),
            (
                "not at the agent-frame origin",
                Box::new(move |w| w.ego_hist[(h - 1) * f + 1] = 0.1),
            ),
            (
                "`ego_future`[5] is NaN",
                Box::new(|w| w.ego_future[5] = f32::NAN),
            ),
            (
                "history step 0 is not valid",
                Box::new(move |w| w.ego_hist[step_feature_index("valid").unwrap()] = 0.0),
            ),
            ("not padding", Box::new(|w| w.widths[2] = 1.0)),
            (
                "has no row at t0",
                Box::new(move |w| {
                    w.hist_mask[h - 1] = 0.0;
                    w.nbr_hist[(h - 1) * f..h * f].fill(0.0);
                }),
            ),
        ];
        for (want, break_it) in cases {
            let mut w = valid();
            break_it(&mut w);
            let found = problems(&w);
            assert!(
                found
                    .iter()
                    .any(|p| p.starts_with("row 40: ") && p.contains(want)),
                "`{want}` not among {found:?}"
            );
        }
    }
}
