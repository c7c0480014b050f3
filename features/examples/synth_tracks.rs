//! Writes `tracks` files of highD-like size straight into a store, for benchmarking
//! `rhp-features` on its own (the full benchmark generates raw highD files with
//! `rhp-ingest synth highd` and ingests them instead).
//!
//! `cargo run --release -p rhp-features --example synth_tracks -- STORE RECORDINGS VEHICLES`
//!
//! Each recording: two roads (driving directions) of three lanes on a 400 m section, 15 minutes
//! at 5 Hz; vehicles enter at random times with a lane-dependent speed and a small random
//! speed of their own, drive at constant velocity and leave; 10 % trucks.
use arrow::array::{
    ArrayRef, BooleanArray, Float64Array, Int32Array, Int64Array, RecordBatch, StringArray,
};
use rhp_schemas::parquet_io::{WriteOptions, write_batches};
use std::sync::Arc;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.len() != 4 {
        eprintln!("usage: synth_tracks STORE RECORDINGS VEHICLES_PER_RECORDING");
        std::process::exit(2);
    }
    let store = std::path::PathBuf::from(&args[1]);
    let recordings: u64 = args[2].parse().expect("RECORDINGS");
    let vehicles: i64 = args[3].parse().expect("VEHICLES");
    for rec in 1..=recordings {
        let name = format!("{rec:02}");
        let batch = recording(&name, rec, vehicles);
        let path = store.join(format!("tracks/highD/{name}.parquet"));
        let schema = rhp_schemas::tracks::tracks_schema();
        write_batches(&path, &schema, &[batch], &WriteOptions::default()).expect("write");
        eprintln!("{}", path.display());
    }
}

fn recording(name: &str, seed: u64, vehicles: i64) -> RecordBatch {
    let mut state = seed.wrapping_mul(2654435761).wrapping_add(12345);
    let mut rnd = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let steps_total = 15 * 60 * 5;
    let (mut id, mut frame, mut t, mut road, mut x, mut y, mut vx, mut ax) = (
        vec![],
        vec![],
        vec![],
        vec![],
        vec![],
        vec![],
        vec![],
        vec![],
    );
    let (mut len, mut wid, mut class, mut lane) = (vec![], vec![], vec![], vec![]);
    for v in 1..=vehicles {
        let r = 1 + (rnd() * 2.0) as i32;
        let l = (rnd() * 3.0) as i32;
        let truck = rnd() < 0.1;
        let speed =
            [36.0, 31.0, 25.0][l as usize] + (rnd() - 0.5) * 3.0 - if truck { 3.0 } else { 0.0 };
        let k0 = (rnd() * steps_total as f64) as i64;
        let n = (420.0 / speed / 0.2) as i64;
        let y0 = -1.9 - 3.8 * l as f64 + (rnd() - 0.5) * 0.5;
        let acc = (rnd() - 0.5) * 0.4;
        for k in 0..n {
            let tt = 0.2 * k as f64;
            id.push(v);
            frame.push(1 + 5 * (k0 + k));
            t.push(0.2 * (k0 + k) as f64);
            road.push(r);
            x.push(-10.0 + speed * tt + 0.5 * acc * tt * tt);
            y.push(y0);
            vx.push(speed + acc * tt);
            ax.push(acc);
            len.push(if truck { 12.0 } else { 4.5 });
            wid.push(if truck { 2.5 } else { 1.9 });
            class.push(if truck { "truck" } else { "car" });
            lane.push(2 + l + 3 * (r - 1));
        }
    }
    let n = id.len();
    let zeros: ArrayRef = Arc::new(Float64Array::from(vec![0.0; n]));
    let f = |v: Vec<f64>| -> ArrayRef { Arc::new(Float64Array::from(v)) };
    let null_ids: ArrayRef = Arc::new(Int64Array::from(vec![None::<i64>; n]));
    let mut cols: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from(vec!["highD"; n])),
        Arc::new(StringArray::from(vec![name; n])),
        Arc::new(Int64Array::from(id)),
        Arc::new(BooleanArray::from(vec![false; n])),
        Arc::new(Int64Array::from(frame)),
        f(t),
        Arc::new(Int32Array::from(road)),
        f(x),
        f(y),
        f(vx),
        zeros.clone(),
        f(ax),
        zeros.clone(),
        zeros,
        f(len),
        f(wid),
        Arc::new(StringArray::from(class)),
        Arc::new(Int32Array::from(lane)),
    ];
    for _ in 0..8 {
        cols.push(null_ids.clone());
    }
    cols.push(Arc::new(BooleanArray::from(vec![None::<bool>; n])));
    cols.push(Arc::new(BooleanArray::from(vec![false; n])));
    RecordBatch::try_new(rhp_schemas::tracks::tracks_schema(), cols).expect("batch")
}
