//! Per-rover work of a `vrs` mount (issue #7 load target): the CatNet
//! engine (GARR, CREU, EBRE; networks N1 and N2 of
//! `config/scenarios/catnet.toml`) is run to 07:00 GPST, then N virtual
//! stations around MATA (±5 km, each with its own `VrsGenerator`, the
//! interpolation point moving 10 m per epoch like a vehicle's GGA) are
//! served 60 epochs: interpolation, synthesis and MSM7 + 1006/1033
//! encoding per rover and epoch, on one thread, borrowing each epoch's
//! snapshot and sharing its per-epoch work (`EpochGeometry`: satellite
//! states, the networks' served signals — built once per epoch as cnrtkd's
//! engine thread does, timed apart). Prints CPU per rover-epoch, the
//! shared per-epoch work, the time one core needs for all N rovers of an
//! epoch (p50/p99 over the epochs) and the resident memory added per
//! rover. This is the CPU part of the load; sockets are not involved.
//! The path measured is the fastest: `VrsGenerator::epoch_into` with one
//! `VrsBuffers` for all rovers and the caster's `encode_epoch`
//! (`msm_encode::encode_msm_into`) appending to one reused buffer, as
//! cnrtkd's epoch server does (no allocation per rover-epoch in the steady
//! state). `--with` measures the allocating `VrsGenerator::epoch_with`
//! instead, `--unshared` the old path (`VrsGenerator::epoch`,
//! everything per rover). `--digest` adds an FNV-1a digest of every byte
//! served (to compare paths; it costs some CPU), `--dump=FILE` writes
//! every rover-epoch's bytes (u32 LE length, bytes).
//!
//! `cargo run --release -p cnrtk-caster --example vrs_load -- [N]`

use std::time::Instant;

use cnrtk_caster::config::MsmFormat;
use cnrtk_caster::vrs::{encode_epoch, station_frames};
use cnrtk_engine::driver::EngineOptions;
use cnrtk_engine::geometry::EpochGeometry;
use cnrtk_engine::interp::InterpOptions;
use cnrtk_engine::snapshot::{LevelStatus, Snapshot};
use cnrtk_engine::vrs::{VrsBuffers, VrsGenerator, VrsOptions};
use cnrtk_gnss::coord::{ecef_to_geodetic, enu_to_ecef};
use cnrtk_tools::pipeline::Recorded;

fn rss_kib() -> u64 {
    std::fs::read_to_string("/proc/self/statm")
        .ok()
        .and_then(|s| s.split_whitespace().nth(1)?.parse::<u64>().ok())
        .map_or(0, |pages| pages * 4)
}

/// FNV-1a 64 offset basis and prime: a digest of every byte served, to
/// check that a faster path gives the same output.
const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
const FNV_PRIME: u64 = 0x0000_0100_0000_01b3;

fn fnv1a(mut h: u64, bytes: &[u8]) -> u64 {
    for &b in bytes {
        h = (h ^ u64::from(b)).wrapping_mul(FNV_PRIME);
    }
    h
}

fn main() -> anyhow::Result<()> {
    let unshared = std::env::args().any(|a| a == "--unshared");
    let with = std::env::args().any(|a| a == "--with");
    let with_digest = std::env::args().any(|a| a == "--digest");
    // `--dump=FILE`: every rover-epoch's bytes (u32 LE length, bytes).
    let dump_path = std::env::args().find_map(|a| a.strip_prefix("--dump=").map(String::from));
    let mut dump = dump_path.as_ref().map(|_| Vec::<u8>::new());
    let n: usize = std::env::args()
        .skip(1)
        .find(|a| !a.starts_with("--"))
        .map(|a| a.parse())
        .transpose()?
        .unwrap_or(1000);
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/scenarios/catnet.toml");
    let scn = cnrtk_tools::scenario::load(&path)?;
    let rec = Recorded::load(&scn)?;
    let mut engine = rec.engine(None, EngineOptions::default())?;
    let feed = ["GARR", "CREU", "EBRE"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let from = 4.0 * 86_400.0 + 7.0 * 3600.0;
    let mut snaps: Vec<Snapshot> = Vec::new();
    rec.run(&mut engine, Some(&feed), |_, out| {
        let tow = out.snapshot.time.tow_s();
        if tow >= from && snaps.len() < 60 {
            snaps.push(out.snapshot.clone());
        }
    });
    let store = engine.ephemerides().clone();
    let mata = rec
        .station("MATA")
        .map(|s| s.arp_ecef_m)
        .ok_or_else(|| anyhow::anyhow!("MATA"))?;
    let origin = ecef_to_geodetic(mata);
    let at = |e: f64, nn: f64| {
        let d = enu_to_ecef(origin, [e, nn, 0.0]);
        [mata[0] + d[0], mata[1] + d[1], mata[2] + d[2]]
    };
    let rss0 = rss_kib();
    let mut rovers: Vec<(VrsGenerator, [f64; 2])> = (0..n)
        .map(|i| {
            let e = ((i * 7919) % 10_000) as f64 - 5000.0;
            let nn = ((i * 104_729) % 10_000) as f64 - 5000.0;
            let opts = VrsOptions {
                max_level: LevelStatus::NetworkFixed,
                station_id: (i % 4095 + 1) as u16,
                ..VrsOptions::default()
            };
            (VrsGenerator::new(at(e, nn), opts), [e, nn])
        })
        .collect();
    let mut buf = Vec::with_capacity(4096);
    let mut bufs = VrsBuffers::new();
    let mut per_epoch_s = Vec::new();
    let mut bytes = 0usize;
    let mut sats = 0usize;
    let mut shared_s = 0.0;
    let mut total = 0.0;
    let mut digest = FNV_OFFSET;
    for (k, snap) in snaps.iter().enumerate() {
        let t_shared = Instant::now();
        let shared = EpochGeometry::new(snap, &store, &InterpOptions::default());
        shared_s += t_shared.elapsed().as_secs_f64();
        let t0 = Instant::now();
        for (g, en) in rovers.iter_mut() {
            let user = at(en[0] + 10.0 * k as f64, en[1]);
            buf.clear();
            if k % 10 == 0 {
                buf.extend_from_slice(&station_frames(1, g.pos_ecef_m(), false));
            }
            if unshared || with {
                let epoch = if unshared {
                    g.epoch(snap, "N1", user, &store)
                } else {
                    g.epoch_with(snap, "N1", user, &store, &shared)
                };
                if let Ok(epoch) = epoch {
                    sats += epoch.sats.len();
                    encode_epoch(&epoch, MsmFormat::Msm7, &mut buf);
                }
            } else if let Ok(epoch) = g.epoch_into(snap, "N1", user, &store, &shared, &mut bufs) {
                sats += epoch.sats.len();
                encode_epoch(epoch, MsmFormat::Msm7, &mut buf);
            }
            bytes += buf.len();
            if with_digest {
                digest = fnv1a(digest, &buf);
            }
            if let Some(d) = dump.as_mut() {
                d.extend_from_slice(&(buf.len() as u32).to_le_bytes());
                d.extend_from_slice(&buf);
            }
        }
        let dt = t0.elapsed().as_secs_f64();
        total += dt;
        per_epoch_s.push(dt);
    }
    let rss1 = rss_kib();
    if let (Some(p), Some(d)) = (&dump_path, &dump) {
        std::fs::write(p, d)?;
    }
    per_epoch_s.sort_by(f64::total_cmp);
    let q = |p: f64| per_epoch_s[((per_epoch_s.len() - 1) as f64 * p).round() as usize];
    let rover_epochs = (n * snaps.len()) as f64;
    println!(
        "{{\"rovers\":{n},\"path\":\"{}\",\"epochs\":{},\"shared_ms_per_epoch\":{:.3},\"cpu_us_per_rover_epoch\":{:.2},\"epoch_all_rovers_p50_ms\":{:.1},\"epoch_all_rovers_p99_ms\":{:.1},\"bytes_per_rover_epoch\":{:.0},\"sats_per_rover_epoch\":{:.2},\"rss_kib_per_rover\":{:.2},\"output_fnv1a\":{}}}",
        if unshared {
            "epoch"
        } else if with {
            "epoch_with"
        } else {
            "epoch_into"
        },
        snaps.len(),
        shared_s / snaps.len() as f64 * 1e3,
        total / rover_epochs * 1e6,
        q(0.5) * 1e3,
        q(0.99) * 1e3,
        bytes as f64 / rover_epochs,
        sats as f64 / rover_epochs,
        rss1.saturating_sub(rss0) as f64 / n as f64,
        // Only `--digest` hashes the bytes; without it there is none.
        if with_digest {
            format!("\"{digest:016x}\"")
        } else {
            "null".to_string()
        },
    );
    Ok(())
}
