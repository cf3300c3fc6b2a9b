//! `cnrtk eval boundary` (DESIGN §6 figure 2; Song, Park & Kee 2013, Table 2
//! and Figs. 7–8): the discontinuity a rover sees in its between-satellite
//! corrections when it changes network.
//!
//! A virtual user moves along a straight path (`--path LAT,LON:LAT,LON`, in
//! degrees; default: from the first network's master to the scenario's
//! user station). At every epoch and at each of `--points` evenly spaced
//! points of the path, the user corrections of the two networks
//! (`--networks N1,N2`; default the user's `switch` from/to, else the first
//! two networks) are interpolated at the same point
//! ([`cnrtk_engine::interp::interpolate`], DESIGN §2.3, paper eqs. 4–5), and
//! for every satellite i and phase signal the jump of switching from the
//! first network to the second is
//!
//! `J^i = ∇(δφ_n2 − δφ_n1) / λ` cycles, `∇` = satellite i minus a reference
//! satellite r (the highest at the point among those both networks serve).
//!
//! By paper eq. 6, `J` is the integer `∇δN` difference of the two networks'
//! levels plus the difference of the two interpolations (weights and
//! stations). The jump is reported as its integer part `round(J)` (the level
//! difference) and its fractional part `J − round(J)` (the interpolation
//! difference) separately. Only signals both networks serve at `Leveled`
//! status (leveling on) or at `NetworkFixed` or better (leveling off) count.
//!
//! What the physics gives, and what the tests assert: with leveling the
//! integer part is 0 everywhere; with leveling off it is ≥ 1 cycle on some
//! satellite pairs (the masters' own levels differ). The fractional part is
//! bounded only where both interpolations are the same: at a station that
//! both networks share, both give that station's own (leveled) correction,
//! so the whole jump is below 0.05 cycle there. Between stations, two
//! networks with different stations interpolate differently and the
//! fraction is the interpolation difference (reported, not bounded). For
//! CatNet's `N1 = GARR → CREU, EBRE` and `N2 = EBRE → GARR, CREU` all
//! three stations are shared, the weights at a point are the same in both
//! and the fraction is rounding noise everywhere.
//!
//! Runs leveled and unleveled in one call unless `--leveling` is given.
//! Summary (last stdout line): `{"max_jump_cycles_leveled":x,
//! "max_jump_cycles_unleveled":y, ...}` with the integer and fractional
//! maxima, the fraction of jumps with an integer part ≥ 1 and the maximum at
//! shared stations; with `--out DIR`: `boundary.json` (per point and per
//! satellite) and `boundary.svg` / `boundary_time.svg`.

use super::table1::{leveling_option, load_window, window_options, RunError};
use super::{EvalError, OutDir};
use crate::args::Args;
use crate::pipeline::Recorded;
use crate::plot::{line_chart, Series};
use crate::scenario::Scenario;
use cnrtk_engine::driver::EngineOptions;
use cnrtk_engine::interp::{interpolate, InterpOptions, InterpolationMethod, UserCorrections};
use cnrtk_engine::leveling::LevelingMode;
use cnrtk_engine::snapshot::LevelStatus;
use cnrtk_gnss::coord::{ecef_to_enu, ecef_to_geodetic, geodetic_to_ecef, norm, sub, Geodetic};
use cnrtk_gnss::{GpsTime, Sat, SignalCode};
use serde_json::json;
use std::collections::{BTreeMap, BTreeSet};

/// A point of the path.
#[derive(Debug, Clone, PartialEq)]
pub struct PathPoint {
    pub pos_ecef_m: [f64; 3],
    /// Distance from the start of the path, metres.
    pub along_m: f64,
    /// The station both networks share that lies at this point, if any.
    pub shared_station: Option<String>,
}

/// What to evaluate.
#[derive(Debug, Clone)]
pub struct BoundaryOptions {
    pub engine: EngineOptions,
    pub interp: InterpOptions,
    /// First and second network.
    pub networks: (String, String),
    pub path: Vec<PathPoint>,
}

/// The jumps of one satellite signal at one point and epoch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Jump {
    pub time: GpsTime,
    pub point: usize,
    pub sat: Sat,
    pub reference: Sat,
    pub signal: SignalCode,
    /// `J`, cycles.
    pub cycles: f64,
}

impl Jump {
    /// `round(J)`: the level difference.
    pub fn integer(&self) -> i64 {
        self.cycles.round() as i64
    }
    /// `J − round(J)`: the interpolation difference.
    pub fn fraction(&self) -> f64 {
        self.cycles - self.cycles.round()
    }
}

/// Statistics of one run (one leveling mode).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BoundaryRun {
    pub epochs: usize,
    pub jumps: usize,
    pub max_jump_cycles: f64,
    pub max_integer_cycles: i64,
    pub max_fraction_cycles: f64,
    /// Jumps with `|round(J)| ≥ 1`.
    pub integer_jumps: usize,
    /// Largest `|J|` at points on a shared station (`None`: no such point).
    pub max_jump_at_shared_station_cycles: Option<f64>,
    pub jumps_at_shared_station: usize,
    /// Per path point: largest `|J|`, `|round J|`, `|J − round J|`, jumps.
    pub per_point: Vec<(f64, i64, f64, usize)>,
    /// Per satellite: (largest |round J|, largest |J − round J|, integers seen).
    pub per_sat: BTreeMap<Sat, (i64, f64, BTreeSet<i64>)>,
    /// Per epoch: (seconds since the first, largest |J| over the points).
    pub series: Vec<(f64, f64)>,
}

impl BoundaryRun {
    fn add(&mut self, j: &Jump, path: &[PathPoint]) {
        let a = j.cycles.abs();
        let (i, f) = (j.integer().abs(), j.fraction().abs());
        self.jumps += 1;
        self.max_jump_cycles = self.max_jump_cycles.max(a);
        self.max_integer_cycles = self.max_integer_cycles.max(i);
        self.max_fraction_cycles = self.max_fraction_cycles.max(f);
        self.integer_jumps += usize::from(i >= 1);
        if path[j.point].shared_station.is_some() {
            self.jumps_at_shared_station += 1;
            let m = self.max_jump_at_shared_station_cycles.get_or_insert(0.0);
            *m = m.max(a);
        }
        let p = &mut self.per_point[j.point];
        p.0 = p.0.max(a);
        p.1 = p.1.max(i);
        p.2 = p.2.max(f);
        p.3 += 1;
        let s = self
            .per_sat
            .entry(j.sat)
            .or_insert((0, 0.0, BTreeSet::new()));
        s.0 = s.0.max(i);
        s.1 = s.1.max(f);
        s.2.insert(j.integer());
    }

    /// Jumps with an integer part ≥ 1 over all jumps.
    pub fn integer_jump_fraction(&self) -> Option<f64> {
        (self.jumps > 0).then(|| self.integer_jumps as f64 / self.jumps as f64)
    }
}

/// The between-satellite jumps of switching from `a` to `b` at one point,
/// over the signals both serve at `min_level` or better.
pub fn jumps_at(
    a: &UserCorrections,
    b: &UserCorrections,
    min_level: LevelStatus,
    time: GpsTime,
    point: usize,
) -> Vec<Jump> {
    // (sat, signal) → (phase a, phase b, wavelength, elevation).
    let index = |u: &UserCorrections| -> BTreeMap<(Sat, SignalCode), (f64, f64, f64)> {
        u.corrections
            .iter()
            .filter(|c| c.level <= min_level)
            .filter_map(|c| {
                Some((
                    (c.sat, c.signal),
                    (c.phase_m?, c.wavelength_m?, c.elevation_rad),
                ))
            })
            .collect()
    };
    let (ia, ib) = (index(a), index(b));
    let mut both: BTreeMap<SignalCode, Vec<(Sat, f64, f64, f64)>> = BTreeMap::new();
    for (key, (pa, lam, el)) in &ia {
        if let Some((pb, _, _)) = ib.get(key) {
            both.entry(key.1)
                .or_default()
                .push((key.0, pb - pa, *lam, *el));
        }
    }
    let mut out = Vec::new();
    for (signal, list) in both {
        let Some(&(reference, d_r, _, _)) = list
            .iter()
            .max_by(|x, y| x.3.total_cmp(&y.3).then_with(|| y.0.cmp(&x.0)))
        else {
            continue;
        };
        for &(sat, d, lam, _) in &list {
            if sat == reference {
                continue;
            }
            out.push(Jump {
                time,
                point,
                sat,
                reference,
                signal,
                cycles: (d - d_r) / lam,
            });
        }
    }
    out
}

/// Runs the engine with `mode` and collects the jumps along the path.
pub fn evaluate(
    rec: &Recorded,
    opts: &BoundaryOptions,
    mode: LevelingMode,
) -> Result<BoundaryRun, RunError> {
    let mut eopts = opts.engine.clone();
    eopts.leveling.mode = mode;
    let (n1, n2) = (&opts.networks.0, &opts.networks.1);
    let feed: BTreeSet<String> = rec
        .networks
        .iter()
        .filter(|n| n.id == *n1 || n.id == *n2)
        .flat_map(|n| std::iter::once(n.master.clone()).chain(n.auxiliaries.iter().cloned()))
        .collect();
    let nets: Vec<_> = rec
        .networks
        .iter()
        .filter(|n| n.id == *n1 || n.id == *n2)
        .cloned()
        .collect();
    for id in [n1, n2] {
        if !nets.iter().any(|n| &n.id == id) {
            return Err(EvalError::BadOption {
                option: "networks",
                value: id.clone(),
                expected: "networks of the scenario",
            }
            .into());
        }
    }
    let mut engine = rec.engine(Some(nets), eopts)?;
    let min_level = match mode {
        LevelingMode::On => LevelStatus::Leveled,
        LevelingMode::Off => LevelStatus::NetworkFixed,
    };
    let mut run = BoundaryRun {
        per_point: vec![(0.0, 0, 0.0, 0); opts.path.len()],
        ..BoundaryRun::default()
    };
    let mut t0 = None;
    rec.run(&mut engine, Some(&feed), |eng, out| {
        run.epochs += 1;
        let t = out.snapshot.time;
        let t0 = *t0.get_or_insert(t);
        let mut worst: Option<f64> = None;
        for (k, p) in opts.path.iter().enumerate() {
            let store = eng.ephemerides();
            let (Ok(a), Ok(b)) = (
                interpolate(&out.snapshot, n1, p.pos_ecef_m, store, &opts.interp),
                interpolate(&out.snapshot, n2, p.pos_ecef_m, store, &opts.interp),
            ) else {
                continue;
            };
            for j in jumps_at(&a, &b, min_level, t, k) {
                let w = worst.get_or_insert(0.0);
                *w = w.max(j.cycles.abs());
                run.add(&j, &opts.path);
            }
        }
        if let Some(w) = worst {
            run.series.push((t.diff_s(t0), w));
        }
    });
    Ok(run)
}

/// Parses `LAT,LON:LAT,LON` (degrees).
pub fn parse_path(v: &str) -> Result<[(f64, f64); 2], EvalError> {
    let bad = || EvalError::BadOption {
        option: "path",
        value: v.to_string(),
        expected: "LAT,LON:LAT,LON in degrees",
    };
    let (a, b) = v.split_once(':').ok_or_else(bad)?;
    let point = |s: &str| -> Result<(f64, f64), EvalError> {
        let (la, lo) = s.split_once(',').ok_or_else(bad)?;
        let la: f64 = la.trim().parse().map_err(|_| bad())?;
        let lo: f64 = lo.trim().parse().map_err(|_| bad())?;
        if !(-90.0..=90.0).contains(&la) || !(-180.0..=360.0).contains(&lo) {
            return Err(bad());
        }
        Ok((la, lo))
    };
    Ok([point(a)?, point(b)?])
}

/// `points` evenly spaced points (ends included) on the straight line
/// between two ECEF positions (interpolated in latitude, longitude and
/// height); a point within `at_station_m` horizontally of a station both
/// networks share is marked with it.
pub fn path_points(
    from_ecef_m: [f64; 3],
    to_ecef_m: [f64; 3],
    points: usize,
    shared: &BTreeMap<String, [f64; 3]>,
    at_station_m: f64,
) -> Vec<PathPoint> {
    let (a, b) = (ecef_to_geodetic(from_ecef_m), ecef_to_geodetic(to_ecef_m));
    let n = points.max(2);
    (0..n)
        .map(|k| {
            let f = k as f64 / (n - 1) as f64;
            let pos = if k == 0 {
                from_ecef_m
            } else if k == n - 1 {
                to_ecef_m
            } else {
                geodetic_to_ecef(Geodetic {
                    lat_rad: a.lat_rad + f * (b.lat_rad - a.lat_rad),
                    lon_rad: a.lon_rad + f * (b.lon_rad - a.lon_rad),
                    height_m: a.height_m + f * (b.height_m - a.height_m),
                })
            };
            let g = ecef_to_geodetic(pos);
            let shared_station = shared
                .iter()
                .find(|(_, s)| {
                    let e = ecef_to_enu(g, sub(**s, pos));
                    e[0].hypot(e[1]) <= at_station_m
                })
                .map(|(id, _)| id.clone());
            PathPoint {
                pos_ecef_m: pos,
                along_m: norm(sub(pos, from_ecef_m)),
                shared_station,
            }
        })
        .collect()
}

/// An end of `--path`: the exact position of a scenario station within
/// 100 m (horizontally) of it, else the point at the height of the nearest
/// station.
fn path_end(lat_lon_deg: (f64, f64), stations: &BTreeMap<String, [f64; 3]>) -> [f64; 3] {
    let g = Geodetic::from_degrees(lat_lon_deg.0, lat_lon_deg.1, 0.0);
    let p0 = geodetic_to_ecef(g);
    let nearest = stations
        .values()
        .map(|s| {
            let e = ecef_to_enu(g, sub(*s, p0));
            (e[0].hypot(e[1]), *s)
        })
        .min_by(|x, y| x.0.total_cmp(&y.0));
    match nearest {
        Some((d, s)) if d <= 100.0 => s,
        Some((_, s)) => geodetic_to_ecef(Geodetic {
            height_m: ecef_to_geodetic(s).height_m,
            ..g
        }),
        None => p0,
    }
}

/// The default networks: the user's switch, else the first two.
fn default_networks(scn: &Scenario) -> Option<(String, String)> {
    if let Some(sw) = scn.user.as_ref().and_then(|u| u.switch.as_ref()) {
        return Some((sw.from.clone(), sw.to.clone()));
    }
    match scn.networks.as_slice() {
        [a, b, ..] => Some((a.id.clone(), b.id.clone())),
        _ => None,
    }
}

fn run_json(r: &BoundaryRun, path: &[PathPoint]) -> serde_json::Value {
    let per_point: Vec<serde_json::Value> = r
        .per_point
        .iter()
        .zip(path)
        .map(|((a, i, f, n), p)| {
            let g = ecef_to_geodetic(p.pos_ecef_m);
            json!({
                "along_km": p.along_m / 1000.0,
                "lat_deg": g.lat_rad.to_degrees(),
                "lon_deg": g.lon_rad.to_degrees(),
                "shared_station": p.shared_station,
                "max_jump_cycles": a,
                "max_integer_cycles": i,
                "max_fraction_cycles": f,
                "jumps": n,
            })
        })
        .collect();
    let per_sat: serde_json::Map<String, serde_json::Value> = r
        .per_sat
        .iter()
        .map(|(s, (i, f, set))| {
            (
                s.to_string(),
                json!({"max_integer_cycles": i, "max_fraction_cycles": f, "integers": set}),
            )
        })
        .collect();
    json!({"per_point": per_point, "per_sat": per_sat})
}

/// The options this command takes (each `--NAME VALUE`); `cnrtk help`
/// names every one (tested).
pub const OPTIONS: &[&str] = &[
    "scenario",
    "path",
    "networks",
    "points",
    "leveling",
    "interpolation",
    "start",
    "end",
    "duration-s",
    "out",
];
/// Its switches (`--NAME`, no value).
pub const SWITCHES: &[&str] = &[];

/// `cnrtk eval boundary --scenario FILE [--path LAT,LON:LAT,LON]
/// [--networks N1,N2] [--points N] [--leveling master|off]
/// [--interpolation linear|idw] [--start T] [--end T] [--duration-s S]
/// [--out DIR]`.
pub fn run(args: &[String]) -> anyhow::Result<()> {
    let a = Args::parse(args, OPTIONS, SWITCHES)?;
    let scn = super::scenario_of(&a)?.ok_or_else(|| anyhow::anyhow!("missing --scenario"))?;
    let networks = match a.optional("networks") {
        Some(v) => match v.split_once(',') {
            Some((x, y)) => (x.trim().to_string(), y.trim().to_string()),
            None => {
                return Err(EvalError::BadOption {
                    option: "networks",
                    value: v.to_string(),
                    expected: "two network ids N1,N2",
                }
                .into())
            }
        },
        None => default_networks(&scn)
            .ok_or_else(|| anyhow::anyhow!("the scenario has fewer than two networks"))?,
    };
    let points: usize = match a.optional("points") {
        None => 11,
        Some(v) => v
            .parse()
            .ok()
            .filter(|n| *n >= 2)
            .ok_or_else(|| EvalError::BadOption {
                option: "points",
                value: v.to_string(),
                expected: "an integer ≥ 2",
            })?,
    };
    let mut interp = InterpOptions::default();
    match a.optional("interpolation") {
        None | Some("linear") => {}
        Some("idw") => interp.method = InterpolationMethod::InverseDistance,
        Some(v) => {
            return Err(EvalError::BadOption {
                option: "interpolation",
                value: v.to_string(),
                expected: "linear or idw",
            }
            .into())
        }
    }
    let (start, end) = window_options(&a, &scn)?;
    let rec = load_window(&scn, start, end)?;
    let positions = rec.positions();
    let net_stations = |id: &str| -> BTreeSet<String> {
        rec.networks
            .iter()
            .filter(|n| n.id == id)
            .flat_map(|n| std::iter::once(n.master.clone()).chain(n.auxiliaries.iter().cloned()))
            .collect()
    };
    let (s1, s2) = (net_stations(&networks.0), net_stations(&networks.1));
    let shared: BTreeMap<String, [f64; 3]> = s1
        .intersection(&s2)
        .filter_map(|s| positions.get(s).map(|p| (s.clone(), *p)))
        .collect();
    let (from, to) = match a.optional("path") {
        Some(v) => {
            let [p, q] = parse_path(v)?;
            (path_end(p, &positions), path_end(q, &positions))
        }
        None => {
            let master = rec
                .networks
                .iter()
                .find(|n| n.id == networks.0)
                .map(|n| n.master.clone())
                .ok_or_else(|| anyhow::anyhow!("unknown network {}", networks.0))?;
            let (_, user) = super::user_position_ecef_m(&scn)?;
            (positions[&master], user)
        }
    };
    let path = path_points(from, to, points, &shared, interp.at_station_m);
    let opts = BoundaryOptions {
        engine: EngineOptions::default(),
        interp,
        networks,
        path,
    };
    let modes: Vec<LevelingMode> = match leveling_option(&a)? {
        Some(m) => vec![m],
        None => vec![LevelingMode::On, LevelingMode::Off],
    };
    let mut runs: BTreeMap<&'static str, BoundaryRun> = BTreeMap::new();
    for m in modes {
        let name = match m {
            LevelingMode::On => "leveled",
            LevelingMode::Off => "unleveled",
        };
        runs.insert(name, evaluate(&rec, &opts, m)?);
    }
    let mut summary = json!({
        "networks": [opts.networks.0, opts.networks.1],
        "points": opts.path.len(),
        "path_km": opts.path.last().map_or(0.0, |p| p.along_m / 1000.0),
    });
    for (name, r) in &runs {
        summary[format!("max_jump_cycles_{name}")] = json!(r.max_jump_cycles);
        summary[format!("max_integer_cycles_{name}")] = json!(r.max_integer_cycles);
        summary[format!("max_fraction_cycles_{name}")] = json!(r.max_fraction_cycles);
        summary[format!("integer_jump_fraction_{name}")] = json!(r.integer_jump_fraction());
        summary[format!("max_jump_at_shared_station_cycles_{name}")] =
            json!(r.max_jump_at_shared_station_cycles);
        summary[format!("jumps_{name}")] = json!(r.jumps);
        summary[format!("epochs_{name}")] = json!(r.epochs);
    }
    if let Some(out) = OutDir::from_args(&a)? {
        let mut details = json!({ "summary": summary.clone() });
        for (name, r) in &runs {
            details[*name] = run_json(r, &opts.path);
        }
        out.write_json("boundary.json", &details)?;
        let along: Vec<Series> = runs
            .iter()
            .map(|(name, r)| {
                let pts = r
                    .per_point
                    .iter()
                    .zip(&opts.path)
                    .filter(|(p, _)| p.3 > 0)
                    .map(|(p, q)| (q.along_m / 1000.0, p.0))
                    .collect();
                Series::line(name, pts)
            })
            .collect();
        let title = format!(
            "Switching {} → {}: largest between-satellite jump along the path",
            opts.networks.0, opts.networks.1
        );
        out.write(
            "boundary.svg",
            line_chart(
                &title,
                "distance along the path (km)",
                "|jump| (cycles)",
                &along,
            )
            .as_bytes(),
        )?;
        let time: Vec<Series> = runs
            .iter()
            .map(|(name, r)| {
                Series::line(
                    name,
                    r.series.iter().map(|(s, v)| (s / 3600.0, *v)).collect(),
                )
            })
            .collect();
        out.write(
            "boundary_time.svg",
            line_chart(
                "Largest between-satellite jump over the path, per epoch",
                "time since start (h)",
                "|jump| (cycles)",
                &time,
            )
            .as_bytes(),
        )?;
    }
    super::print_summary(&summary);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use cnrtk_engine::interp::{UserCorrection, WeightKind, Weights};
    use cnrtk_gnss::System;

    fn user(network: &str, phases: &[(u8, f64, LevelStatus)]) -> UserCorrections {
        UserCorrections {
            time: GpsTime::new(1575, 0.0),
            network: network.to_string(),
            weights: Weights {
                kind: WeightKind::Plane,
                by_station: BTreeMap::new(),
                spread_ratio: 1.0,
                fell_back: false,
            },
            corrections: phases
                .iter()
                .map(|&(prn, phase_m, level)| UserCorrection {
                    sat: Sat::new(System::Gps, prn),
                    signal: SignalCode::new('1', 'C'),
                    code_m: Some(0.0),
                    phase_m: Some(phase_m),
                    code_rate_m_s: None,
                    phase_rate_m_s: None,
                    wavelength_m: Some(0.2),
                    elevation_rad: 0.1 * f64::from(prn),
                    tropo_m: 0.0,
                    iode: 0,
                    slip: false,
                    lock_s: 0.0,
                    level,
                    ambiguities: Vec::new(),
                })
                .collect(),
        }
    }

    #[test]
    fn jump_is_the_between_satellite_difference_in_cycles_split_into_integer_and_fraction() {
        use LevelStatus::{Float, Leveled};
        // G03 is the highest (reference); the common 1 m cancels.
        let a = user(
            "N1",
            &[(1, 0.0, Leveled), (2, 0.0, Leveled), (3, 0.0, Leveled)],
        );
        let b = user(
            "N2",
            &[(1, 1.0 + 0.41, Leveled), (2, 1.0, Float), (3, 1.0, Leveled)],
        );
        let j = jumps_at(&a, &b, Leveled, a.time, 0);
        assert_eq!(j.len(), 1, "G02 is Float in N2: left out");
        assert_eq!((j[0].sat.prn, j[0].reference.prn), (1, 3));
        assert!((j[0].cycles - 2.05).abs() < 1e-12);
        assert_eq!(j[0].integer(), 2);
        assert!((j[0].fraction() - 0.05).abs() < 1e-12);
    }

    #[test]
    fn path_parses_degrees_and_rejects_garbage() {
        assert_eq!(
            parse_path("41.29,1.91:41.54,2.43").expect("valid"),
            [(41.29, 1.91), (41.54, 2.43)]
        );
        for bad in ["41.29,1.91", "a,b:c,d", "95,1:40,1", "41,1:40"] {
            assert!(parse_path(bad).is_err(), "{bad}");
        }
    }
}
