//! `rhp-ingest synth highd`: raw recordings in highD's exact format from a traffic simulation.
//!
//! Format choices where FORMATS.md leaves the real files' definition open: `dhw` is the gap
//! from the front bumper to the preceding vehicle's rear bumper, `thw = dhw / v`, `ttc =
//! dhw / (v - v_preceding)` while closing in and 0 otherwise; neighbours in the adjacent lanes
//! are `preceding` when wholly ahead of the vehicle's front, `following` when wholly behind its
//! rear, and `alongside` when they overlap it.
//!
//! With `--truth`, `NN_truth.csv` holds the simulator's state per frame in the road frame at
//! full precision (`frame,id,x,y,vx,vy,ax,ay,lane_id` and the eight neighbour ids, 0 for none),
//! for round-trip tests of the ingest.
pub mod sim;

use crate::{Error, Result};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use rhp_schemas::enums::AgentClass;
use rhp_schemas::runtime::atomic::write_atomic;
use sim::{FRAME_RATE, Simulation, simulate};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Options of `rhp-ingest synth highd`.
#[derive(Debug, Clone)]
pub struct SynthHighdOptions {
    /// Output folder (created).
    pub out: PathBuf,
    /// Number of recordings.
    pub recordings: u32,
    /// Minutes per recording (highD's are about 15).
    pub minutes: f64,
    /// Random seed: the same seed gives the same files.
    pub seed: u64,
    /// Id of the first recording (later ones follow on).
    pub first_recording: u32,
    /// Also write `NN_truth.csv`: the simulator's own road-frame state at full precision.
    pub truth: bool,
    /// Worker threads (default: one per core).
    pub threads: Option<usize>,
}

impl SynthHighdOptions {
    /// Two recordings of one minute into `out`, seed 7, numbered from 1, without the truth
    /// files, one thread per core.
    pub fn new(out: impl Into<PathBuf>) -> Self {
        SynthHighdOptions {
            out: out.into(),
            recordings: 2,
            minutes: 1.0,
            seed: 7,
            first_recording: 1,
            truth: false,
            threads: None,
        }
    }
}

/// Runs the generator; returns a one-line summary.
pub fn run(args: &SynthHighdOptions) -> Result<String> {
    rhp_schemas::runtime::cli::init_threads(args.threads)?;
    let start = std::time::Instant::now();
    let written = generate(args)?;
    let rows: u64 = written.iter().map(|w| w.rows).sum();
    let vehicles: u64 = written.iter().map(|w| w.vehicles).sum();
    Ok(format!(
        "synth highd: {} recordings, {vehicles} vehicles, {rows} rows in {} ({:.1} s)",
        written.len(),
        args.out.display(),
        start.elapsed().as_secs_f64()
    ))
}

/// What one generated recording holds.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Generated {
    /// Recording id (`01`).
    pub id: String,
    /// Vehicles.
    pub vehicles: u64,
    /// Rows of `NN_tracks.csv`.
    pub rows: u64,
}

/// Writes the recordings of `args` (deterministic for `args.seed`), in parallel.
pub fn generate(args: &SynthHighdOptions) -> Result<Vec<Generated>> {
    if !(args.minutes > 0.0 && args.minutes.is_finite()) {
        return Err(Error::usage(format!(
            "--minutes {} must be positive",
            args.minutes
        )));
    }
    if args.recordings == 0
        || args.first_recording == 0
        || args.first_recording + args.recordings > 100
    {
        return Err(Error::usage(
            "recordings must be numbered 01..99 (--first-recording, --recordings)".into(),
        ));
    }
    std::fs::create_dir_all(&args.out).map_err(|e| Error::io(&args.out, e))?;
    let frames = (args.minutes * 60.0 * f64::from(FRAME_RATE)).round() as i64;
    (args.first_recording..args.first_recording + args.recordings)
        .into_par_iter()
        .map(|number| {
            let mut rng = ChaCha8Rng::seed_from_u64(
                args.seed
                    .wrapping_mul(1_000_003)
                    .wrapping_add(u64::from(number)),
            );
            let simulation = simulate(&mut rng, frames);
            write_recording(&args.out, number, &simulation, &mut rng, args.truth)
        })
        .collect()
}

/// Image-frame state of a road-frame sample (FORMATS.md, inverted): (x centre, y centre,
/// vx, vy, ax, ay).
fn to_image(direction: i32, s: &sim::Sample) -> [f64; 6] {
    if direction == 2 {
        [s.x, -s.y, s.vx, -s.vy, s.ax, -s.ay]
    } else {
        [-s.x, s.y, -s.vx, s.vy, -s.ax, s.ay]
    }
}

fn write_recording(
    out: &Path,
    number: u32,
    sim: &Simulation,
    rng: &mut ChaCha8Rng,
    truth: bool,
) -> Result<Generated> {
    let id = format!("{number:02}");
    let markings: Vec<f64> = sim.markings[0]
        .iter()
        .chain(&sim.markings[1])
        .copied()
        .collect();
    let lane_id = |yc: f64| 1 + markings.iter().filter(|m| **m <= yc).count() as i64;
    let io = |p: &Path| {
        let p = p.to_path_buf();
        move |e: std::io::Error| rhp_schemas::Error::io(p.clone(), e)
    };

    let tracks_path = out.join(format!("{id}_tracks.csv"));
    let mut rows = 0u64;
    let mut line = Vec::with_capacity(256);
    write_atomic(&tracks_path, |w| {
        w.write_all(crate::highd::format::TRACKS.header().as_bytes())
            .map_err(io(&tracks_path))?;
        w.write_all(b"\n").map_err(io(&tracks_path))?;
        for t in &sim.tracks {
            let direction = sim.roads[t.road].direction;
            let sign = if direction == 2 { 1.0 } else { -1.0 };
            for s in &t.samples {
                let [xc, yc, xv, yv, xa, ya] = to_image(direction, s);
                let has_preceding = s.neighbours[0].is_some();
                let thw = if has_preceding && s.vx > 0.0 {
                    s.dhw / s.vx
                } else {
                    0.0
                };
                let ttc = if has_preceding && s.vx > s.preceding_v && s.dhw > 0.0 {
                    s.dhw / (s.vx - s.preceding_v)
                } else {
                    0.0
                };
                line.clear();
                push_int(&mut line, s.frame);
                push_int(&mut line, i64::from(t.id));
                for v in [
                    xc - t.length / 2.0,
                    yc - t.width / 2.0,
                    t.length,
                    t.width,
                    xv,
                    yv,
                    xa,
                    ya,
                    s.front_sight,
                    s.back_sight,
                    s.dhw,
                    thw,
                    ttc,
                    if has_preceding {
                        sign * s.preceding_v
                    } else {
                        0.0
                    },
                ] {
                    push_fixed2(&mut line, v);
                }
                for n in s.neighbours {
                    push_int(&mut line, n.map_or(0, i64::from));
                }
                push_int(&mut line, lane_id(yc));
                line.pop();
                line.push(b'\n');
                w.write_all(&line).map_err(io(&tracks_path))?;
                rows += 1;
            }
        }
        Ok(())
    })?;

    let meta_path = out.join(format!("{id}_tracksMeta.csv"));
    let (mut cars, mut trucks, mut distance, mut time) = (0i64, 0i64, 0.0, 0.0);
    write_atomic(&meta_path, |w| {
        writeln!(w, "{}", crate::highd::format::TRACKS_META.header()).map_err(io(&meta_path))?;
        for t in &sim.tracks {
            let (first, last) = (&t.samples[0], &t.samples[t.samples.len() - 1]);
            let speeds = t.samples.iter().map(|s| s.vx.abs());
            let (min_v, max_v) = speeds
                .clone()
                .fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v), b.max(v)));
            let mean_v = speeds.sum::<f64>() / t.samples.len() as f64;
            let with_preceding = t.samples.iter().filter(|s| s.neighbours[0].is_some());
            let min_or = |it: &mut dyn Iterator<Item = f64>| {
                it.fold(None, |m: Option<f64>, v| Some(m.map_or(v, |m| m.min(v))))
                    .unwrap_or(-1.0)
            };
            let min_dhw = min_or(&mut with_preceding.clone().map(|s| s.dhw));
            let min_thw = min_or(
                &mut with_preceding
                    .clone()
                    .filter(|s| s.vx > 0.0)
                    .map(|s| s.dhw / s.vx),
            );
            let min_ttc = min_or(
                &mut with_preceding
                    .filter(|s| s.vx > s.preceding_v && s.dhw > 0.0)
                    .map(|s| s.dhw / (s.vx - s.preceding_v)),
            );
            let lane_changes = t
                .samples
                .windows(2)
                .filter(|p| p[0].lane != p[1].lane)
                .count();
            let traveled = (last.x - first.x).abs();
            distance += traveled;
            time += t.samples.len() as f64 / f64::from(FRAME_RATE);
            let class = match t.class {
                AgentClass::Truck => {
                    trucks += 1;
                    "Truck"
                }
                _ => {
                    cars += 1;
                    "Car"
                }
            };
            let mut row = Vec::new();
            push_int(&mut row, i64::from(t.id));
            push_fixed2(&mut row, t.length);
            push_fixed2(&mut row, t.width);
            push_int(&mut row, first.frame);
            push_int(&mut row, last.frame);
            push_int(&mut row, t.samples.len() as i64);
            row.extend_from_slice(class.as_bytes());
            row.push(b',');
            push_int(&mut row, i64::from(sim.roads[t.road].direction));
            for v in [traveled, min_v, max_v, mean_v, min_dhw, min_thw, min_ttc] {
                push_fixed2(&mut row, v);
            }
            push_int(&mut row, lane_changes as i64);
            row.pop();
            row.push(b'\n');
            w.write_all(&row).map_err(io(&meta_path))?;
        }
        Ok(())
    })?;

    let rec_path = out.join(format!("{id}_recordingMeta.csv"));
    let location = rng.random_range(1..=6);
    let speed_limit = [-1.0, 33.33, 36.11][rng.random_range(0..3)];
    let month = format!(
        "{:02}.{}",
        rng.random_range(1..=12),
        rng.random_range(2017..=2018)
    );
    let weekday = ["Mon", "Tue", "Wed", "Thu", "Fri"][rng.random_range(0..5)];
    let start = format!(
        "{:02}:{:02}",
        rng.random_range(7..18),
        rng.random_range(0..60)
    );
    let join = |m: &[f64]| m.iter().map(|v| fixed2(*v)).collect::<Vec<_>>().join(";");
    let record = format!(
        "{},{},{location},{},{month},{weekday},{start},{},{},{},{},{cars},{trucks},{},{}\n",
        number,
        FRAME_RATE,
        fixed2(speed_limit),
        scientific(sim.frames as f64 / f64::from(FRAME_RATE)),
        fixed2(distance),
        fixed2(time),
        sim.tracks.len(),
        join(&sim.markings[0]),
        join(&sim.markings[1]),
    );
    let text = format!(
        "{}\n{record}",
        crate::highd::format::RECORDING_META.header()
    );
    rhp_schemas::runtime::atomic::write_bytes_atomic(&rec_path, text.as_bytes())?;

    if truth {
        let truth_path = out.join(format!("{id}_truth.csv"));
        write_atomic(&truth_path, |w| {
            writeln!(
                w,
                "frame,id,x,y,vx,vy,ax,ay,lane_id,{}",
                rhp_schemas::tracks::NEIGHBOUR_ID_COLUMNS.join(",")
            )
            .map_err(io(&truth_path))?;
            for t in &sim.tracks {
                let direction = sim.roads[t.road].direction;
                for s in &t.samples {
                    let yc = to_image(direction, s)[1];
                    let neighbours: Vec<String> = s
                        .neighbours
                        .iter()
                        .map(|n| n.map_or(0, |id| id).to_string())
                        .collect();
                    writeln!(
                        w,
                        "{},{},{},{},{},{},{},{},{},{}",
                        s.frame,
                        t.id,
                        s.x,
                        s.y,
                        s.vx,
                        s.vy,
                        s.ax,
                        s.ay,
                        lane_id(yc),
                        neighbours.join(",")
                    )
                    .map_err(io(&truth_path))?;
                }
            }
            Ok(())
        })?;
    }
    Ok(Generated {
        id,
        vehicles: sim.tracks.len() as u64,
        rows,
    })
}

fn push_int(buf: &mut Vec<u8>, v: i64) {
    let _ = write!(buf, "{v},");
}

/// Appends `v` with two decimals and a comma, as `%.2f` would (never `-0.00`).
fn push_fixed2(buf: &mut Vec<u8>, v: f64) {
    let r = (v * 100.0).round() as i64;
    if r < 0 {
        buf.push(b'-');
    }
    let a = r.unsigned_abs();
    let _ = write!(buf, "{}.{:02},", a / 100, a % 100);
}

/// `v` with two decimals.
pub fn fixed2(v: f64) -> String {
    let mut b = Vec::new();
    push_fixed2(&mut b, v);
    b.pop();
    String::from_utf8(b).unwrap_or_default()
}

/// `v` as C's `%e` writes it (`9.015600e+02`), the format of highD's `duration`.
pub fn scientific(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return "0.000000e+00".into();
    }
    let mut exp = v.abs().log10().floor() as i32;
    let mut mantissa = v / 10f64.powi(exp);
    if (mantissa.abs() * 1e6).round() / 1e6 >= 10.0 {
        mantissa /= 10.0;
        exp += 1;
    }
    format!(
        "{mantissa:.6}e{}{:02}",
        if exp < 0 { '-' } else { '+' },
        exp.abs()
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn number_formats_match_the_real_files() {
        assert_eq!(scientific(901.56), "9.015600e+02");
        assert_eq!(scientific(0.0123), "1.230000e-02");
        assert_eq!(scientific(9.9999999), "1.000000e+01");
        assert_eq!(fixed2(-0.001), "0.00");
        assert_eq!(
            fixed2(-1.005),
            "-1.00".replace("1.00", &format!("{:.2}", 1.005f64))
        );
        assert_eq!(fixed2(362.255), format!("{:.2}", 362.255f64 + 1e-9));
        assert_eq!(fixed2(40.85), "40.85");
    }
}
