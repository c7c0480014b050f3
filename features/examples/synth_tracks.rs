//! Writes `tracks` files of highD-like size straight into a store, for benchmarking
//! `rhp-features` on its own (the full benchmark generates raw highD files with
//! `rhp-ingest synth highd` and ingests them instead).
//!
//! `cargo run --release -p rhp-features --example synth_tracks -- STORE RECORDINGS VEHICLES`
//!
//! Each recording: two roads (driving directions) of three lanes on a 400 m section, 15 minutes
//! at 5 Hz; vehicles enter at random times with a lane-dependent speed and a small random
//! speed of their own, drive at constant velocity and leave; 10 % trucks.
use rhp_schemas::enums::{AgentClass, Dataset};
use rhp_schemas::tracks::TrackRows;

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
        let rows = recording(&name, rec, vehicles);
        let path = store.join(format!("tracks/highD/{name}.parquet"));
        rows.write(&path, "{}").expect("write");
        eprintln!("{}", path.display());
    }
}

fn recording(name: &str, seed: u64, vehicles: i64) -> TrackRows {
    let mut state = seed.wrapping_mul(2654435761).wrapping_add(12345);
    let mut rnd = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let steps_total = 15 * 60 * 5;
    let mut rows = TrackRows::default();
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
            rows.dataset.push(Dataset::HighD);
            rows.recording.push(name.to_string());
            rows.agent_id.push(v);
            rows.is_ego.push(false);
            rows.frame.push(1 + 5 * (k0 + k));
            rows.t.push(0.2 * (k0 + k) as f64);
            rows.road.push(r);
            rows.x.push(-10.0 + speed * tt + 0.5 * acc * tt * tt);
            rows.y.push(y0);
            rows.vx.push(speed + acc * tt);
            rows.vy.push(0.0);
            rows.ax.push(acc);
            rows.ay.push(0.0);
            rows.heading.push(0.0);
            rows.length.push(if truck { 12.0 } else { 4.5 });
            rows.width.push(if truck { 2.5 } else { 1.9 });
            rows.class.push(if truck {
                AgentClass::Truck
            } else {
                AgentClass::Car
            });
            rows.lane_id.push(Some(2 + l + 3 * (r - 1)));
            for nb in &mut rows.neighbours {
                nb.push(None);
            }
            rows.in_event.push(None);
            rows.length_is_default.push(false);
        }
    }
    rows
}
