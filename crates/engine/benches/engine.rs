//! Engine time per epoch (issue #5): 100 stations on a triangular grid
//! ~60 km apart, 150 triangular networks over them, 30 GPS satellites,
//! dual-frequency observations at 30 s (the synthetic input of
//! `tests/support`, DESIGN §2: compact corrections, network AR, leveling).
//!
//! The engine is warmed up until the networks are fixed and leveled (the
//! counts are printed), then criterion measures [`Engine::process`] on the
//! following epochs, in order; when they run out the engine restarts from
//! a copy of the warmed-up state (outside the timing).
//!
//! `cargo bench -p cnrtk-engine --bench engine`

#[path = "../tests/support/mod.rs"]
mod support;

use cnrtk_engine::driver::{Engine, EngineOptions};
use cnrtk_engine::leveling::NetworkStatus;
use cnrtk_gnss::{GpsTime, ObsEpoch};
use criterion::{BatchSize, Criterion, SamplingMode};
use std::cell::RefCell;
use std::collections::BTreeMap;
use std::hint::black_box;
use std::time::{Duration, Instant};
use support::{constellation, Layout, Sim, SimOptions};

const STATIONS_ROWS: usize = 10;
const STATIONS_COLS: usize = 10;
const NETWORKS: usize = 150;
const SATELLITES: u8 = 30;
const DT_S: f64 = 30.0;
/// Epochs before measuring: the L1 search needs 60 epochs of a pair.
const WARM_UP_EPOCHS: usize = 80;
/// Epochs measured in sequence before the engine restarts from the warm copy.
const MEASURED_EPOCHS: usize = 40;

type Epochs = Vec<(GpsTime, BTreeMap<String, ObsEpoch>)>;

fn report(engine_out: &cnrtk_engine::driver::EngineEpoch) -> String {
    let s = &engine_out.summaries;
    let fixed: usize = s.values().map(|x| x.fixed_pairs).sum();
    let pairs: usize = s.values().map(|x| x.pairs).sum();
    let wl: usize = s.values().map(|x| x.wide_lane_fixed).sum();
    let leveled = s
        .values()
        .filter(|x| x.status != NetworkStatus::Unleveled)
        .count();
    let sats: usize = s.values().map(|x| x.leveled_sats).sum();
    format!(
        "{} networks: L1 fixed pairs {fixed}/{pairs}, wide lanes {wl}, leveled networks {leveled}, \
         leveled satellites {sats} (mean {:.1} per network), closure failures {}",
        s.len(),
        sats as f64 / s.len().max(1) as f64,
        engine_out.leveling_l1.closure_failures.len()
    )
}

fn setup() -> (Engine, Epochs) {
    let layout = Layout::triangle_grid(STATIONS_ROWS, STATIONS_COLS, 60.0, 36.0, 127.5, NETWORKS);
    assert_eq!(layout.stations.len(), 100);
    assert_eq!(layout.networks.len(), NETWORKS);
    let t0 = GpsTime::new(2300, 300_000.0);
    let eph = constellation(SATELLITES, t0, layout.center, 45.0, 5);
    let mut sim = Sim::new(layout.clone(), eph.clone(), SimOptions::new(t0, DT_S, 5));
    let mut engine = Engine::new(
        layout.networks.clone(),
        layout.positions(),
        EngineOptions::default(),
    )
    .expect("a valid network layout");
    for e in eph {
        engine.add_ephemeris(e);
    }
    let mut spent = Duration::ZERO;
    let mut last = None;
    for k in 0..WARM_UP_EPOCHS {
        let (t, obs) = sim.epoch(k);
        if k == 0 {
            let (min_el, n) = sim.visibility();
            eprintln!(
                "input: {} stations, {} networks, {n} satellites seen by every station (lowest {:.1}°)",
                layout.stations.len(),
                layout.networks.len(),
                min_el.to_degrees()
            );
        }
        let start = Instant::now();
        let out = engine.process(t, &obs);
        spent += start.elapsed();
        if k + 1 == WARM_UP_EPOCHS {
            last = Some(out);
        }
    }
    let (min_el, n) = sim.visibility();
    eprintln!(
        "warm-up: {WARM_UP_EPOCHS} epochs, {:.1} ms per epoch (plain timing); after it {n} satellites \
         everywhere (lowest {:.1}°)",
        spent.as_secs_f64() * 1e3 / WARM_UP_EPOCHS as f64,
        min_el.to_degrees()
    );
    if let Some(out) = &last {
        eprintln!("warm-up end: {}", report(out));
    }
    let epochs: Epochs = (WARM_UP_EPOCHS..WARM_UP_EPOCHS + MEASURED_EPOCHS)
        .map(|k| sim.epoch(k))
        .collect();
    (engine, epochs)
}

fn bench(c: &mut Criterion) {
    let (warm, epochs) = setup();
    // The state the measured epochs see at their end.
    {
        let mut e = warm.clone();
        let mut last = None;
        let start = Instant::now();
        for (t, obs) in &epochs {
            last = Some(e.process(*t, obs));
        }
        eprintln!(
            "measured epochs (plain timing): {:.1} ms per epoch",
            start.elapsed().as_secs_f64() * 1e3 / epochs.len() as f64
        );
        if let Some(out) = &last {
            eprintln!("measured epochs end: {}", report(out));
        }
    }
    let engine = RefCell::new(warm.clone());
    let next = RefCell::new(0usize);
    let mut group = c.benchmark_group("engine");
    group
        .sample_size(10)
        .sampling_mode(SamplingMode::Flat)
        .warm_up_time(Duration::from_secs(3))
        .measurement_time(Duration::from_secs(40));
    group.bench_function("process_100_stations_150_networks_30_sats", |b| {
        b.iter_batched(
            || {
                let mut k = next.borrow_mut();
                if *k == epochs.len() {
                    *engine.borrow_mut() = warm.clone();
                    *k = 0;
                }
                *k += 1;
                *k - 1
            },
            |k| {
                let (t, obs) = &epochs[k];
                black_box(engine.borrow_mut().process(*t, obs))
            },
            BatchSize::PerIteration,
        )
    });
    group.finish();
}

fn main() {
    let mut c = Criterion::default().configure_from_args();
    bench(&mut c);
    c.final_summary();
}
