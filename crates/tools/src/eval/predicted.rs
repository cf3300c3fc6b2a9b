//! `cnrtk eval predicted` (DESIGN §6 figure 3; Song, Park & Kee 2013,
//! eq. 10): the position error a rover at a known point would get from the
//! interpolated corrections, predicted from the correction errors alone.
//!
//! The user is the scenario's `[user] station` U (known coordinates, in no
//! network). Its own corrections carry its own integer level, so U is
//! resolved against each network as if it were one more auxiliary: the
//! engine runs over copies of the user's two networks (the `switch`
//! from/to, else `--networks`) with U added as an auxiliary, and U's own
//! corrections are taken as the *first* network serves them
//! ([`cnrtk_engine::snapshot::NetworkSnapshot::signal`]) — on that
//! network's level, which is the common level when leveled. At each epoch
//! the user is in the first network before the switch time and in the
//! second one from then on; its interpolated corrections come from that
//! network without U (U removed from the network's stations,
//! [`cnrtk_engine::interp::interpolate`] at U's position, DESIGN §2.3).
//! Per satellite i (GPS, band-1 phase, at or above `--mask-deg`, served at
//! `Leveled` with leveling on or at `NetworkFixed` or better with it off,
//! both for U's own and the interpolated correction):
//!
//! `d^i = δφ_u,interp^i − δφ_U,own^i` (metres),
//!
//! what is left is the interpolation error plus, after a switch between
//! networks on different levels, `λ·∇δN` of the two levels. Eq. 10 maps it
//! to a position error by least squares, `dx = (HᵀH)⁻¹Hᵀ d`, H rows
//! `[−e_E, −e_N, −e_U, 1]` (line-of-sight unit vector at U in east, north,
//! up, and a clock term that takes up what is common to all satellites).
//! Epochs with fewer than 5 such satellites are left out. Statistics over
//! the epochs from `--skip-s` after the start: horizontal 2DRMS
//! `2·√mean(e²+n²)` and vertical RMS `√mean(u²)`, also before and after the
//! switch.
//!
//! Runs leveled and unleveled in one call unless `--leveling` is given.
//! Summary (last stdout line): `{"h_2drms_m_leveled":x,
//! "h_2drms_m_unleveled":y,"v_rms_m_leveled":z, ...}`; with `--out DIR`:
//! `predicted.json` (per epoch e/n/u errors) and `predicted.svg`
//! (horizontal error over time, leveled vs unleveled).

use super::table1::{leveling_option, load_window, window_options, RunError};
use super::{EvalError, OutDir};
use crate::args::Args;
use crate::pipeline::Recorded;
use crate::plot::{line_chart, Series};
use crate::scenario::Scenario;
use cnrtk_engine::driver::EngineOptions;
use cnrtk_engine::interp::{interpolate, InterpOptions};
use cnrtk_engine::leveling::LevelingMode;
use cnrtk_engine::netar::NetworkDef;
use cnrtk_engine::snapshot::{LevelStatus, Snapshot};
use cnrtk_gnss::{GpsTime, Sat, SignalCode, System};
use serde_json::json;
use std::collections::{BTreeMap, BTreeSet};

/// What to evaluate.
#[derive(Debug, Clone)]
pub struct PredictedOptions {
    pub engine: EngineOptions,
    pub interp: InterpOptions,
    /// The user station and its known position (ECEF metres).
    pub user: String,
    pub user_pos_ecef_m: [f64; 3],
    /// The network before and after the switch.
    pub networks: (String, String),
    /// The switch time (`None`: the first network throughout).
    pub switch_at: Option<GpsTime>,
    /// Satellites below this elevation at the user are left out, radians.
    pub mask_rad: f64,
    /// Epochs this long after the first are left out of the statistics, seconds.
    pub skip_s: f64,
}

/// The predicted error at one epoch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpochError {
    pub time: GpsTime,
    /// In the second network (after the switch).
    pub switched: bool,
    /// East, north, up, metres.
    pub enu_m: [f64; 3],
    pub sats: usize,
}

/// Horizontal 2DRMS and vertical RMS of a set of epochs.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Stats {
    pub epochs: usize,
    pub h_2drms_m: Option<f64>,
    pub v_rms_m: Option<f64>,
}

impl Stats {
    /// Of the errors given.
    pub fn of<'a>(errors: impl Iterator<Item = &'a EpochError>) -> Stats {
        let (mut n, mut h2, mut v2) = (0usize, 0.0, 0.0);
        for e in errors {
            n += 1;
            h2 += e.enu_m[0] * e.enu_m[0] + e.enu_m[1] * e.enu_m[1];
            v2 += e.enu_m[2] * e.enu_m[2];
        }
        let nf = n as f64;
        Stats {
            epochs: n,
            h_2drms_m: (n > 0).then(|| 2.0 * (h2 / nf).sqrt()),
            v_rms_m: (n > 0).then(|| (v2 / nf).sqrt()),
        }
    }
}

/// The result of one run.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PredictedRun {
    pub epochs: usize,
    /// Per epoch with a solution (all, including the skipped start).
    pub errors: Vec<EpochError>,
    /// Over the evaluated epochs.
    pub all: Stats,
    pub before_switch: Stats,
    pub after_switch: Stats,
}

/// Solves the least-squares position (east, north, up) and clock from the
/// per-satellite range errors `d` (metres) with line-of-sight rows from
/// azimuth/elevation (radians). `None` when singular.
pub fn position_error(rows: &[(f64, f64, f64)]) -> Option<[f64; 3]> {
    // rows: (azimuth, elevation, d).
    let mut n = [[0.0f64; 4]; 4];
    let mut b = [0.0f64; 4];
    for &(az, el, d) in rows {
        let h = [-az.sin() * el.cos(), -az.cos() * el.cos(), -el.sin(), 1.0];
        for i in 0..4 {
            b[i] += h[i] * d;
            for j in 0..4 {
                n[i][j] += h[i] * h[j];
            }
        }
    }
    let x = solve4(n, b)?;
    Some([x[0], x[1], x[2]])
}

/// Gaussian elimination with partial pivoting of a 4×4 system.
fn solve4(mut a: [[f64; 4]; 4], mut b: [f64; 4]) -> Option<[f64; 4]> {
    for col in 0..4 {
        let p = (col..4).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[p][col].abs() < 1e-12 {
            return None;
        }
        a.swap(col, p);
        b.swap(col, p);
        let pivot = a[col];
        for r in col + 1..4 {
            let f = a[r][col] / pivot[col];
            for (c, v) in a[r].iter_mut().enumerate().skip(col) {
                *v -= f * pivot[c];
            }
            b[r] -= f * b[col];
        }
    }
    let mut x = [0.0; 4];
    for r in (0..4).rev() {
        let s: f64 = (r + 1..4).map(|c| a[r][c] * x[c]).sum();
        x[r] = (b[r] - s) / a[r][r];
    }
    Some(x)
}

/// The snapshot with `user` taken out of network `network` (its stations
/// and levels), for interpolating at the user from the other stations.
fn without_user(snapshot: &Snapshot, network: &str, user: &str) -> Snapshot {
    let mut s = snapshot.clone();
    if let Some(n) = s.networks.get_mut(network) {
        n.auxiliaries.retain(|a| a != user);
        n.levels.remove(user);
    }
    s
}

/// The user's networks with the user added as an auxiliary.
pub fn augmented_networks(
    rec: &Recorded,
    networks: &(String, String),
    user: &str,
) -> Result<Vec<NetworkDef>, EvalError> {
    let mut out = Vec::new();
    for id in [&networks.0, &networks.1] {
        if out.iter().any(|n: &NetworkDef| &n.id == id) {
            continue;
        }
        let mut n = rec
            .networks
            .iter()
            .find(|n| &n.id == id)
            .cloned()
            .ok_or_else(|| EvalError::BadOption {
                option: "networks",
                value: id.clone(),
                expected: "networks of the scenario",
            })?;
        if n.master == user {
            return Err(EvalError::BadOption {
                option: "networks",
                value: id.clone(),
                expected: "networks whose master is not the user station",
            });
        }
        if !n.auxiliaries.iter().any(|a| a == user) {
            n.auxiliaries.push(user.to_string());
        }
        out.push(n);
    }
    Ok(out)
}

/// Runs the engine with `mode` and predicts the user's error per epoch.
pub fn evaluate(
    rec: &Recorded,
    opts: &PredictedOptions,
    mode: LevelingMode,
) -> Result<PredictedRun, RunError> {
    let nets = augmented_networks(rec, &opts.networks, &opts.user)?;
    let feed: BTreeSet<String> = nets
        .iter()
        .flat_map(|n| std::iter::once(n.master.clone()).chain(n.auxiliaries.iter().cloned()))
        .collect();
    let mut eopts = opts.engine.clone();
    eopts.leveling.mode = mode;
    let mut engine = rec.engine(Some(nets), eopts)?;
    let min_level = match mode {
        LevelingMode::On => LevelStatus::Leveled,
        LevelingMode::Off => LevelStatus::NetworkFixed,
    };
    let mut run = PredictedRun::default();
    let mut t0 = None;
    let user = opts.user.as_str();
    rec.run(&mut engine, Some(&feed), |eng, out| {
        run.epochs += 1;
        let snap = &out.snapshot;
        let t = snap.time;
        t0.get_or_insert(t);
        let switched = opts.switch_at.is_some_and(|s| t.diff_s(s) >= -1e-6);
        let net = if switched {
            &opts.networks.1
        } else {
            &opts.networks.0
        };
        let (Some(own_net), Some(own_st)) = (
            snap.networks.get(&opts.networks.0),
            snap.stations.get(user).filter(|s| s.time == t),
        ) else {
            return;
        };
        let reduced = without_user(snap, net, user);
        let Ok(uc) = interpolate(
            &reduced,
            net,
            opts.user_pos_ecef_m,
            eng.ephemerides(),
            &opts.interp,
        ) else {
            return;
        };
        let interp: BTreeMap<(Sat, SignalCode), f64> = uc
            .corrections
            .iter()
            .filter(|c| c.level <= min_level)
            .filter_map(|c| Some(((c.sat, c.signal), c.phase_m?)))
            .collect();
        let mut rows = Vec::new();
        let mut seen: BTreeSet<Sat> = BTreeSet::new();
        for (&(sat, sig), s) in &own_st.signals {
            if sat.system != System::Gps
                || sig.band_number() != 1
                || seen.contains(&sat)
                || s.elevation_rad < opts.mask_rad
            {
                continue;
            }
            let own = own_net.signal(user, (sat, sig), s);
            let (Some(p_own), Some(p_int)) = (own.phase_m, interp.get(&(sat, sig))) else {
                continue;
            };
            if own.level > min_level {
                continue;
            }
            seen.insert(sat);
            rows.push((s.azimuth_rad, s.elevation_rad, p_int - p_own));
        }
        if rows.len() < 5 {
            return;
        }
        if let Some(enu_m) = position_error(&rows) {
            run.errors.push(EpochError {
                time: t,
                switched,
                enu_m,
                sats: rows.len(),
            });
        }
    });
    let from = t0.map(|t: GpsTime| t.add_s(opts.skip_s));
    let used = |e: &&EpochError| from.is_none_or(|f| e.time.diff_s(f) >= -1e-6);
    run.all = Stats::of(run.errors.iter().filter(used));
    run.before_switch = Stats::of(run.errors.iter().filter(used).filter(|e| !e.switched));
    run.after_switch = Stats::of(run.errors.iter().filter(used).filter(|e| e.switched));
    Ok(run)
}

/// The user's networks and switch time: the scenario's `switch`, else
/// `--networks N1[,N2]` (no switch).
fn user_networks(
    scn: &Scenario,
    given: Option<&str>,
) -> Result<((String, String), Option<GpsTime>), EvalError> {
    if let Some(v) = given {
        let (a, b) = v.split_once(',').unwrap_or((v, v));
        let at = scn
            .user
            .as_ref()
            .and_then(|u| u.switch.as_ref())
            .map(|s| s.at)
            .filter(|_| a != b);
        return Ok(((a.trim().to_string(), b.trim().to_string()), at));
    }
    match scn.user.as_ref().and_then(|u| u.switch.as_ref()) {
        Some(sw) => Ok(((sw.from.clone(), sw.to.clone()), Some(sw.at))),
        None => match scn.networks.first() {
            Some(n) => Ok(((n.id.clone(), n.id.clone()), None)),
            None => Err(EvalError::BadOption {
                option: "networks",
                value: String::new(),
                expected: "a scenario with a network",
            }),
        },
    }
}

fn stats_json(s: &Stats) -> serde_json::Value {
    json!({"epochs": s.epochs, "h_2drms_m": s.h_2drms_m, "v_rms_m": s.v_rms_m})
}

/// The options this command takes (each `--NAME VALUE`); `cnrtk help`
/// names every one (tested).
pub const OPTIONS: &[&str] = &[
    "scenario",
    "networks",
    "leveling",
    "mask-deg",
    "skip-s",
    "start",
    "end",
    "duration-s",
    "out",
];
/// Its switches (`--NAME`, no value).
pub const SWITCHES: &[&str] = &[];

/// `cnrtk eval predicted --scenario FILE [--networks N1,N2]
/// [--leveling master|off] [--mask-deg D] [--skip-s S] [--start T]
/// [--end T] [--duration-s S] [--out DIR]`.
pub fn run(args: &[String]) -> anyhow::Result<()> {
    let a = Args::parse(args, OPTIONS, SWITCHES)?;
    let scn = super::scenario_of(&a)?.ok_or_else(|| anyhow::anyhow!("missing --scenario"))?;
    let (user, user_pos) = super::user_position_ecef_m(&scn)?;
    let (networks, switch_at) = user_networks(&scn, a.optional("networks"))?;
    let num = |name: &'static str, default: f64| -> Result<f64, EvalError> {
        match a.optional(name) {
            None => Ok(default),
            Some(v) => v
                .parse()
                .ok()
                .filter(|x: &f64| x.is_finite() && *x >= 0.0)
                .ok_or_else(|| EvalError::BadOption {
                    option: name,
                    value: v.to_string(),
                    expected: "a non-negative number",
                }),
        }
    };
    let opts = PredictedOptions {
        engine: EngineOptions::default(),
        interp: InterpOptions::default(),
        user,
        user_pos_ecef_m: user_pos,
        networks,
        switch_at,
        mask_rad: num("mask-deg", 10.0)?.to_radians(),
        skip_s: num("skip-s", 0.0)?,
    };
    let (start, end) = window_options(&a, &scn)?;
    let rec = load_window(&scn, start, end)?;
    let modes: Vec<LevelingMode> = match leveling_option(&a)? {
        Some(m) => vec![m],
        None => vec![LevelingMode::On, LevelingMode::Off],
    };
    let mut runs: BTreeMap<&'static str, PredictedRun> = BTreeMap::new();
    for m in modes {
        let name = match m {
            LevelingMode::On => "leveled",
            LevelingMode::Off => "unleveled",
        };
        runs.insert(name, evaluate(&rec, &opts, m)?);
    }
    let mut summary = json!({
        "user": opts.user,
        "networks": [opts.networks.0, opts.networks.1],
        "switch_tow_s": opts.switch_at.map(|t| t.tow_s()),
    });
    for (name, r) in &runs {
        summary[format!("h_2drms_m_{name}")] = json!(r.all.h_2drms_m);
        summary[format!("v_rms_m_{name}")] = json!(r.all.v_rms_m);
        summary[format!("epochs_{name}")] = json!(r.all.epochs);
        summary[format!("h_2drms_m_{name}_before_switch")] = json!(r.before_switch.h_2drms_m);
        summary[format!("h_2drms_m_{name}_after_switch")] = json!(r.after_switch.h_2drms_m);
        summary[format!("v_rms_m_{name}_after_switch")] = json!(r.after_switch.v_rms_m);
    }
    if let Some(out) = OutDir::from_args(&a)? {
        let mut details = json!({ "summary": summary.clone() });
        for (name, r) in &runs {
            let per: Vec<serde_json::Value> = r
                .errors
                .iter()
                .map(|e| {
                    json!({"gps_week": e.time.week(), "tow_s": e.time.tow_s(),
                        "switched": e.switched, "east_m": e.enu_m[0], "north_m": e.enu_m[1],
                        "up_m": e.enu_m[2], "sats": e.sats})
                })
                .collect();
            details[*name] = json!({
                "all": stats_json(&r.all),
                "before_switch": stats_json(&r.before_switch),
                "after_switch": stats_json(&r.after_switch),
                "epochs": per,
            });
        }
        out.write_json("predicted.json", &details)?;
        let t0 = runs
            .values()
            .filter_map(|r| r.errors.first().map(|e| e.time))
            .min_by(|a, b| a.diff_s(*b).total_cmp(&0.0));
        let series: Vec<Series> = runs
            .iter()
            .map(|(name, r)| {
                let pts = r
                    .errors
                    .iter()
                    .map(|e| {
                        let x = t0.map_or(0.0, |t| e.time.diff_s(t) / 3600.0);
                        (x, e.enu_m[0].hypot(e.enu_m[1]))
                    })
                    .collect();
                Series::line(name, pts)
            })
            .collect();
        let title = match opts.switch_at {
            Some(at) => format!(
                "Predicted horizontal error at {} ({} → {} at TOW {:.0} s)",
                opts.user,
                opts.networks.0,
                opts.networks.1,
                at.tow_s()
            ),
            None => format!("Predicted horizontal error at {}", opts.user),
        };
        out.write(
            "predicted.svg",
            line_chart(
                &title,
                "time since first solution (h)",
                "horizontal error (m)",
                &series,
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

    #[test]
    fn least_squares_recovers_a_position_offset_and_clock_from_range_errors() {
        // Range errors of a receiver displaced by dx with clock c:
        // d = −e·dx + c (e the line of sight in east/north/up).
        let dx = [0.03, -0.05, 0.08];
        let c = 0.4;
        let rows: Vec<(f64, f64, f64)> = [
            (0.1, 1.2),
            (1.3, 0.5),
            (2.4, 0.7),
            (3.6, 0.3),
            (4.8, 0.9),
            (5.9, 0.4),
        ]
        .iter()
        .map(|&(az, el): &(f64, f64)| {
            let e = [az.sin() * el.cos(), az.cos() * el.cos(), el.sin()];
            (az, el, -(e[0] * dx[0] + e[1] * dx[1] + e[2] * dx[2]) + c)
        })
        .collect();
        let x = position_error(&rows).expect("solvable");
        for k in 0..3 {
            assert!((x[k] - dx[k]).abs() < 1e-9, "{x:?}");
        }
        // A common range error (a level change common to all satellites)
        // goes into the clock: no position error.
        let common: Vec<(f64, f64, f64)> = rows.iter().map(|r| (r.0, r.1, 0.19)).collect();
        let x = position_error(&common).expect("solvable");
        assert!(x.iter().all(|v| v.abs() < 1e-9), "{x:?}");
        // All satellites at one azimuth and elevation: singular.
        assert!(position_error(&[(0.5, 0.5, 1.0); 5]).is_none());
    }
}
