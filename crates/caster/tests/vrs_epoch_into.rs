//! The allocation-free VRS path on real data (CatNet 2010-03-18, networks
//! N1 and N2 of `config/scenarios/catnet.toml`, 06:00–06:20 GPST): 16
//! virtual stations around MATA whose users move 10 m per epoch, half of
//! them changing from N1 to N2 halfway (the same-epoch common step). Per
//! epoch `VrsGenerator::epoch_into`, with one `VrsBuffers` lent to every
//! generator in turn, gives the observations of the unshared
//! `VrsGenerator::epoch` (DESIGN §2.5) to numerical noise — code and phase
//! within 0.1 mm, Doppler within 0.1 mHz, the same lock times and
//! loss-of-lock flags — and `msm_encode::encode_msm_into` of them (MSM4
//! and MSM7, appended to one reused buffer) gives the bytes of
//! `encode_msm`. The allocating shared path, `VrsGenerator::epoch_with`,
//! gives the unshared observations too.

use cnrtk_engine::driver::EngineOptions;
use cnrtk_engine::geometry::EpochGeometry;
use cnrtk_engine::interp::InterpOptions;
use cnrtk_engine::snapshot::{LevelStatus, Snapshot};
use cnrtk_engine::vrs::{VrsBuffers, VrsGenerator, VrsOptions};
use cnrtk_gnss::coord::{ecef_to_geodetic, enu_to_ecef};
use cnrtk_gnss::ephemeris::store::EphemerisStore;
use cnrtk_gnss::signal::wavelength_m;
use cnrtk_gnss::{ObsEpoch, System};
use cnrtk_proto::msm::MsmKind;
use cnrtk_proto::msm_encode::{encode_msm, encode_msm_into, MsmEncodeOptions};
use cnrtk_tools::pipeline::Recorded;
use cnrtk_tools::scenario::{self, parse_gpst};

/// The CatNet network snapshots from 06:00 GPST to `end` (the engine fed
/// GARR, CREU and EBRE), the engine's ephemerides, and the ECEF point `e`,
/// `n` metres east and north of MATA.
fn catnet(end: &str) -> (Vec<Snapshot>, EphemerisStore, impl Fn(f64, f64) -> [f64; 3]) {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/scenarios/catnet.toml");
    let mut scn = scenario::load(&path).expect("config/scenarios/catnet.toml");
    scn.start = parse_gpst("2010-03-18T06:00:00");
    scn.end = parse_gpst(end);
    let rec = Recorded::load(&scn).expect("CatNet data (CNRTK_DATA)");
    let mut engine = rec.engine(None, EngineOptions::default()).expect("engine");
    let feed = ["GARR", "CREU", "EBRE"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let mut snaps = Vec::new();
    rec.run(&mut engine, Some(&feed), |_, out| {
        snaps.push(out.snapshot.clone())
    });
    let store = engine.ephemerides().clone();
    let mata = rec.station("MATA").expect("MATA").arp_ecef_m;
    let origin = ecef_to_geodetic(mata);
    let at = move |e: f64, n: f64| {
        let d = enu_to_ecef(origin, [e, n, 0.0]);
        [mata[0] + d[0], mata[1] + d[1], mata[2] + d[2]]
    };
    (snaps, store, at)
}

/// Largest differences (metres, Hz) between two epochs of the same
/// satellites and signals, lock state equal.
fn differences(a: &ObsEpoch, b: &ObsEpoch) -> (f64, f64, usize) {
    assert_eq!(a.time, b.time);
    assert_eq!(a.station_id, b.station_id);
    assert_eq!(a.sats.len(), b.sats.len());
    let (mut worst_m, mut worst_hz, mut n) = (0.0f64, 0.0f64, 0);
    for (sa, sb) in a.sats.iter().zip(&b.sats) {
        assert_eq!(sa.sat, sb.sat);
        assert_eq!(sa.signals.len(), sb.signals.len(), "{}", sa.sat);
        for (oa, ob) in sa.signals.iter().zip(&sb.signals) {
            assert_eq!(oa.code, ob.code);
            assert_eq!(oa.loss_of_lock, ob.loss_of_lock, "{} {}", sa.sat, oa.code);
            assert_eq!(oa.lock_s, ob.lock_s, "{} {}", sa.sat, oa.code);
            assert_eq!(oa.cnr_dbhz, ob.cnr_dbhz);
            let lam = wavelength_m(sa.sat.system, oa.code, sa.glo_channel).expect("wavelength");
            let d = |x: Option<f64>, y: Option<f64>| match (x, y) {
                (Some(x), Some(y)) => (x - y).abs(),
                (None, None) => 0.0,
                _ => f64::INFINITY,
            };
            worst_m = worst_m
                .max(d(oa.pseudorange_m, ob.pseudorange_m))
                .max(d(oa.phase_cycles, ob.phase_cycles) * lam);
            worst_hz = worst_hz.max(d(oa.doppler_hz, ob.doppler_hz));
            n += 1;
        }
    }
    (worst_m, worst_hz, n)
}

#[test]
fn epoch_into_with_lent_buffers_gives_the_unshared_observations_and_msm_bytes() {
    let (snaps, store, at) = catnet("2010-03-18T06:20:00");
    assert!(snaps.len() >= 30, "{} epochs", snaps.len());
    let mut rovers: Vec<(VrsGenerator, VrsGenerator, [f64; 2])> = (0..16)
        .map(|i| {
            let e = ((i * 7919) % 10_000) as f64 - 5000.0;
            let n = ((i * 104_729) % 10_000) as f64 - 5000.0;
            let opts = VrsOptions {
                // Half of them serve only the common level.
                max_level: if i % 4 < 2 {
                    LevelStatus::Float
                } else {
                    LevelStatus::Leveled
                },
                station_id: i as u16 + 1,
                ..VrsOptions::default()
            };
            let g = VrsGenerator::new(at(e, n), opts);
            (g.clone(), g, [e, n])
        })
        .collect();
    let mut bufs = VrsBuffers::new();
    let mut bytes = Vec::new();
    let half = snaps.len() / 2;
    let (mut worst_m, mut worst_hz, mut signals, mut frames) = (0.0f64, 0.0f64, 0, 0);
    let mut lost_locks = 0;
    for (k, snap) in snaps.iter().enumerate() {
        let shared = EpochGeometry::new(snap, &store, &InterpOptions::default());
        for (i, (plain, fast, en)) in rovers.iter_mut().enumerate() {
            let user = at(en[0] + 10.0 * k as f64, en[1]);
            let net = if i % 2 == 1 && k >= half { "N2" } else { "N1" };
            let a = plain.epoch(snap, net, user, &store);
            let b = fast.epoch_into(snap, net, user, &store, &shared, &mut bufs);
            let (a, b) = match (a, b) {
                (Ok(a), Ok(b)) => (a, b),
                (Err(x), Err(y)) => {
                    assert_eq!(x, y);
                    continue;
                }
                (a, b) => panic!("one path failed: {a:?} / {b:?}"),
            };
            let (m, hz, n) = differences(&a, b);
            worst_m = worst_m.max(m);
            worst_hz = worst_hz.max(hz);
            signals += n;
            lost_locks += b
                .sats
                .iter()
                .flat_map(|s| &s.signals)
                .filter(|o| o.loss_of_lock)
                .count();
            for kind in [MsmKind::Msm4, MsmKind::Msm7] {
                let opts = MsmEncodeOptions {
                    skip_unsupported_signals: true,
                    ..MsmEncodeOptions::default()
                };
                let start = bytes.len();
                let want = encode_msm(b, System::Gps, kind, b.station_id, &opts).expect("encodes");
                let nf = encode_msm_into(b, System::Gps, kind, b.station_id, &opts, &mut bytes)
                    .expect("encodes");
                assert_eq!(nf, want.len());
                assert_eq!(bytes[start..], want.concat()[..]);
                frames += nf;
                if bytes.len() > 1 << 16 {
                    bytes.clear();
                }
            }
        }
    }
    eprintln!(
        "{signals} signals, {frames} frames, {lost_locks} losses of lock; worst {worst_m:.2e} m, {worst_hz:.2e} Hz"
    );
    assert!(signals > 5000, "{signals}");
    assert!(lost_locks > 0, "the arcs start somewhere");
    assert!(worst_m <= 1e-4, "code/phase differ by {worst_m} m");
    assert!(worst_hz <= 1e-4, "Doppler differs by {worst_hz} Hz");
}

/// The shared per-epoch geometry (what cnrtkd publishes with every
/// epoch) gives the virtual observations of the unshared path, on the
/// real CatNet networks: 20 rovers within ±5 km of MATA, moving, half of
/// them moved from N1 to N2 halfway (the previous network is then
/// interpolated too), every signal level served.
#[test]
fn shared_epoch_geometry_gives_the_same_virtual_observations_on_catnet() {
    let (snaps, store, at) = catnet("2010-03-18T06:30:00");
    let opts = VrsOptions {
        max_level: LevelStatus::Float,
        ..VrsOptions::default()
    };
    let mut rovers: Vec<(VrsGenerator, VrsGenerator, [f64; 2])> = (0..20)
        .map(|i| {
            let e = ((i * 7919) % 10_000) as f64 - 5000.0;
            let n = ((i * 104_729) % 10_000) as f64 - 5000.0;
            let g = VrsGenerator::new(at(e, n), opts.clone());
            (g.clone(), g, [e, n])
        })
        .collect();
    let half = snaps.len() / 2;
    let (mut compared, mut worst_m, mut worst_doppler_hz) = (0usize, 0.0f64, 0.0f64);
    for (k, snap) in snaps.iter().enumerate() {
        let shared = EpochGeometry::new(snap, &store, &opts.interp);
        for (i, (plain, with, en)) in rovers.iter_mut().enumerate() {
            let user = at(en[0] + 10.0 * k as f64, en[1]);
            let net = if i % 2 == 1 && k >= half { "N2" } else { "N1" };
            let a = plain.epoch(snap, net, user, &store);
            let b = with.epoch_with(snap, net, user, &store, &shared);
            let (a, b) = match (a, b) {
                (Ok(a), Ok(b)) => (a, b),
                (Err(x), Err(y)) => {
                    assert_eq!(x, y);
                    continue;
                }
                other => panic!("one path failed: {other:?}"),
            };
            assert_eq!(a.sats.len(), b.sats.len());
            for (sa, sb) in a.sats.iter().zip(&b.sats) {
                assert_eq!(sa.sat, sb.sat);
                assert_eq!(sa.signals.len(), sb.signals.len());
                for (oa, ob) in sa.signals.iter().zip(&sb.signals) {
                    assert_eq!(oa.code, ob.code);
                    assert_eq!(oa.loss_of_lock, ob.loss_of_lock);
                    assert_eq!(oa.lock_s, ob.lock_s);
                    let lam = cnrtk_gnss::signal::wavelength_m(sa.sat.system, oa.code, None)
                        .expect("GPS wavelength");
                    let d = |x: Option<f64>, y: Option<f64>| match (x, y) {
                        (Some(x), Some(y)) => (x - y).abs(),
                        (None, None) => 0.0,
                        _ => f64::INFINITY,
                    };
                    worst_m = worst_m
                        .max(d(oa.pseudorange_m, ob.pseudorange_m))
                        .max(d(oa.phase_cycles, ob.phase_cycles) * lam);
                    worst_doppler_hz = worst_doppler_hz.max(d(oa.doppler_hz, ob.doppler_hz));
                    compared += 1;
                }
            }
        }
    }
    assert!(compared > 10_000, "only {compared} observations compared");
    assert!(worst_m <= 1e-4, "observations differ by up to {worst_m} m");
    assert!(
        worst_doppler_hz <= 1e-4,
        "Doppler differs by up to {worst_doppler_hz} Hz"
    );
}
