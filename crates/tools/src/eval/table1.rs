//! `cnrtk eval table1` (DESIGN §6 figure 1; Song, Park & Kee 2013, Table 1):
//! on a simulation with known truth, the between-satellite ambiguity error
//! of every network's master as that network serves it,
//!
//! `∇δN_n^i = (N̂_C^i − N_C^i) − (N̂_C^r − N_C^r)`,
//!
//! N̂ the master C's integer as network n serves it
//! ([`cnrtk_engine::snapshot::NetworkSnapshot::signal`]: its own N̂ of DESIGN §2.1 shifted onto the
//! network's level, or the common level when leveled, §2.4), N the
//! simulator's true integer (`truth.csv`, column `ambiguity_cycles`), i a
//! satellite and r one reference satellite for all networks at that epoch
//! (the satellite served by the most networks; ties: the lowest).
//! Computed for the band-1 and band-2 phase signals (GPS L1 `1C`, L2 `2W`
//! in the simulator).
//!
//! A network serves a satellite when its master has it on both bands at
//! `Leveled` or `NetworkFixed` status and the satellite is not withheld.
//! A (satellite, epoch) with at least two serving networks counts once;
//! it is *identical* when every serving network has the same (L1, L2)
//! `∇δN`. `identical_fraction` = identical / counted. After the paper's
//! leveling it is 1 (eq. 6: what a rover sees when it changes network is
//! `λ·∇δN_C − λ·∇δN_B`, so identical values mean no jump); with leveling
//! off each network keeps its own master's level and the values differ.
//! With leveling on only networks serving the satellite (and the
//! reference) at `Leveled` status are compared — a master's own signals
//! are `NetworkFixed` from the start, before its network is leveled; with
//! leveling off all the `NetworkFixed` ones are. Every differing
//! (satellite, epoch) is counted, and listed in the details with the
//! networks' values and statuses and whether the closure check failed on
//! that satellite at that epoch (an explained exception: the satellite is
//! withheld from the network to blame).
//!
//! Summary: `{"networks":n,"satellite_epochs":m,"identical_fraction":x,...}`
//! (also the counts `identical`, `differing`, `differing_with_closure_failure`,
//! `differing_unexplained`, `excluded_below_level`, `closure_failures` and
//! the fraction of network-epochs leveled); with `--out DIR`: `table1.json` (per network and satellite the values
//! seen and how often, the first [`MAX_LISTED_EXCEPTIONS`] exceptions) and
//! `table1.svg` (identical fraction per epoch).

use super::{EvalError, OutDir};
use crate::args::Args;
use crate::pipeline::{PipelineError, Recorded};
use crate::plot::{line_chart, Series};
use crate::scenario::Scenario;
use cnrtk_engine::driver::{Engine, EngineEpoch, EngineOptions};
use cnrtk_engine::leveling::LevelingMode;
use cnrtk_engine::netar::NetArEpoch;
use cnrtk_engine::snapshot::{LevelStatus, Snapshot};
use cnrtk_engine::EngineError;
use cnrtk_gnss::{GpsTime, Sat, SignalCode};
use serde_json::json;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Errors of the engine-based figures (`table1`, `boundary`, `predicted`).
#[derive(Debug, Error)]
pub enum RunError {
    #[error(transparent)]
    Eval(#[from] EvalError),
    #[error(transparent)]
    Pipeline(#[from] PipelineError),
    #[error("engine: {0}")]
    Engine(#[from] EngineError),
}

/// A time as a map key: GPS week and milliseconds of week.
pub fn time_key(t: GpsTime) -> (i32, i64) {
    (t.week(), (t.tow_s() * 1000.0).round() as i64)
}

/// The true integer ambiguities of a simulation (`truth.csv` of `cnrtk
/// sim`), by receiver, epoch, satellite and signal.
#[derive(Debug, Clone, Default)]
pub struct Truth {
    ambiguity: BTreeMap<(String, (i32, i64), Sat, SignalCode), i64>,
}

impl Truth {
    /// Reads `truth.csv`, keeping the receivers in `receivers` (all when
    /// `None`).
    pub fn read(path: &Path, receivers: Option<&BTreeSet<String>>) -> Result<Truth, EvalError> {
        let text = std::fs::read_to_string(path).map_err(|source| EvalError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let bad = |line: usize, message: String| EvalError::Parse {
            file: path.to_path_buf(),
            line,
            message,
        };
        let mut lines = text.lines().enumerate();
        let header: Vec<&str> = match lines.next() {
            Some((_, h)) => h.split(',').collect(),
            None => return Err(bad(1, "empty file".into())),
        };
        let col = |name: &str| {
            header
                .iter()
                .position(|h| *h == name)
                .ok_or_else(|| bad(1, format!("no column {name:?}")))
        };
        let (c_rx, c_week, c_tow, c_sat, c_sig, c_amb) = (
            col("receiver")?,
            col("gps_week")?,
            col("tow_s")?,
            col("sat")?,
            col("signal")?,
            col("ambiguity_cycles")?,
        );
        let mut ambiguity = BTreeMap::new();
        for (i, line) in lines {
            if line.is_empty() {
                continue;
            }
            let f: Vec<&str> = line.split(',').collect();
            let get = |c: usize| {
                f.get(c)
                    .copied()
                    .ok_or_else(|| bad(i + 1, format!("missing column {}", header[c])))
            };
            let rx = get(c_rx)?;
            if receivers.is_some_and(|r| !r.contains(rx)) {
                continue;
            }
            let week: i32 = get(c_week)?
                .parse()
                .map_err(|_| bad(i + 1, "bad gps_week".into()))?;
            let tow: f64 = get(c_tow)?
                .parse()
                .map_err(|_| bad(i + 1, "bad tow_s".into()))?;
            let sat: Sat = get(c_sat)?
                .parse()
                .map_err(|_| bad(i + 1, "bad sat".into()))?;
            let sig: SignalCode = get(c_sig)?
                .parse()
                .map_err(|_| bad(i + 1, "bad signal".into()))?;
            let amb: i64 = get(c_amb)?
                .parse()
                .map_err(|_| bad(i + 1, "bad ambiguity_cycles".into()))?;
            let t = GpsTime::new(week, tow);
            ambiguity.insert((rx.to_string(), time_key(t), sat, sig), amb);
        }
        Ok(Truth { ambiguity })
    }

    /// The true integer N of `receiver`, satellite and signal at `t`.
    pub fn ambiguity(
        &self,
        receiver: &str,
        t: GpsTime,
        sat: Sat,
        signal: SignalCode,
    ) -> Option<i64> {
        self.ambiguity
            .get(&(receiver.to_string(), time_key(t), sat, signal))
            .copied()
    }

    /// Number of (receiver, epoch, satellite, signal) entries.
    pub fn len(&self) -> usize {
        self.ambiguity.len()
    }

    /// No entries.
    pub fn is_empty(&self) -> bool {
        self.ambiguity.is_empty()
    }
}

/// The per-satellite phase signals of bands 1 and 2 of a station snapshot
/// (the first of each band in signal order).
fn dual_keys(
    signals: impl Iterator<Item = (Sat, SignalCode)>,
) -> BTreeMap<Sat, (SignalCode, SignalCode)> {
    let mut out: BTreeMap<Sat, (Option<SignalCode>, Option<SignalCode>)> = BTreeMap::new();
    for (sat, sig) in signals {
        let e = out.entry(sat).or_default();
        match sig.band_number() {
            1 if e.0.is_none() => e.0 = Some(sig),
            2 if e.1.is_none() => e.1 = Some(sig),
            _ => {}
        }
    }
    out.into_iter()
        .filter_map(|(s, (a, b))| Some((s, (a?, b?))))
        .collect()
}

/// One master's served ambiguity error of one satellite: `N̂ − N` on L1
/// and L2, and the worse of the two level statuses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MasterError {
    pub l1_cycles: i64,
    pub l2_cycles: i64,
    pub level: LevelStatus,
}

/// Per network, per satellite served by its master (see the module notes),
/// `N̂ − N` of the master at the snapshot's epoch.
pub fn master_errors(
    snapshot: &Snapshot,
    truth: &Truth,
) -> BTreeMap<String, BTreeMap<Sat, MasterError>> {
    let t = snapshot.time;
    let mut out = BTreeMap::new();
    for (id, net) in &snapshot.networks {
        let mut per = BTreeMap::new();
        let Some(st) = snapshot.stations.get(&net.master).filter(|s| s.time == t) else {
            out.insert(id.clone(), per);
            continue;
        };
        for (sat, (s1, s2)) in dual_keys(st.signals.keys().copied()) {
            if net.withheld.contains(&sat) {
                continue;
            }
            let served = |sig: SignalCode| {
                let s = st.signals.get(&(sat, sig))?;
                let v = net.signal(&net.master, (sat, sig), s);
                if v.level == LevelStatus::Float {
                    return None;
                }
                let n_true = truth.ambiguity(&net.master, t, sat, sig)?;
                Some((v.ambiguity_cycles? - n_true, v.level))
            };
            if let (Some((e1, l1)), Some((e2, l2))) = (served(s1), served(s2)) {
                per.insert(
                    sat,
                    MasterError {
                        l1_cycles: e1,
                        l2_cycles: e2,
                        level: l1.max(l2),
                    },
                );
            }
        }
        out.insert(id.clone(), per);
    }
    out
}

/// A (satellite, epoch) whose networks do not all have the same `∇δN`.
#[derive(Debug, Clone, PartialEq)]
pub struct Exception {
    pub time: GpsTime,
    pub sat: Sat,
    pub reference: Sat,
    /// Per serving network: (∇δN L1, ∇δN L2, status).
    pub values: BTreeMap<String, (i64, i64, LevelStatus)>,
    /// The closure check failed on this satellite at this epoch.
    pub closure_failure: bool,
}

/// One epoch's comparison across networks.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct EpochComparison {
    /// Reference satellite of the epoch.
    pub reference: Option<Sat>,
    /// Satellites with at least two serving networks.
    pub counted: usize,
    pub identical: usize,
    /// Per network and satellite `(∇δN L1, ∇δN L2)`.
    pub values: BTreeMap<String, BTreeMap<Sat, (i64, i64)>>,
    pub exceptions: Vec<Exception>,
    /// (network, satellite) served below `min_level` (e.g. `NetworkFixed`
    /// only, not yet leveled), left out.
    pub excluded: usize,
}

/// The status a master's satellite needs to be compared: `Leveled` with
/// leveling on (the common level; a master's own signals are always at
/// least `NetworkFixed`, its own network's level), `NetworkFixed` with
/// leveling off (each network's own level).
pub fn compared_level(mode: LevelingMode) -> LevelStatus {
    match mode {
        LevelingMode::On => LevelStatus::Leveled,
        LevelingMode::Off => LevelStatus::NetworkFixed,
    }
}

/// Compares the networks' `∇δN` of one engine epoch (module notes), over
/// the networks serving a satellite (and the reference) at `min_level` or
/// better.
pub fn compare_epoch(out: &EngineEpoch, truth: &Truth, min_level: LevelStatus) -> EpochComparison {
    let mut errors = master_errors(&out.snapshot, truth);
    let mut excluded = 0;
    for per in errors.values_mut() {
        let before = per.len();
        per.retain(|_, e| e.level <= min_level);
        excluded += before - per.len();
    }
    let mut count: BTreeMap<Sat, usize> = BTreeMap::new();
    for per in errors.values() {
        for sat in per.keys() {
            *count.entry(*sat).or_insert(0) += 1;
        }
    }
    let Some(reference) = count
        .iter()
        .max_by(|a, b| a.1.cmp(b.1).then_with(|| b.0.cmp(a.0)))
        .map(|(s, _)| *s)
    else {
        return EpochComparison::default();
    };
    let failed: BTreeSet<Sat> = out
        .leveling_l1
        .closure_failures
        .iter()
        .chain(&out.leveling_wide_lane.closure_failures)
        .map(|f| f.sat)
        .collect();
    let mut cmp = EpochComparison {
        reference: Some(reference),
        excluded,
        ..EpochComparison::default()
    };
    let mut by_sat: BTreeMap<Sat, BTreeMap<String, (i64, i64, LevelStatus)>> = BTreeMap::new();
    for (net, per) in &errors {
        let Some(r) = per.get(&reference) else {
            continue;
        };
        for (sat, e) in per {
            if *sat == reference {
                continue;
            }
            let v = (e.l1_cycles - r.l1_cycles, e.l2_cycles - r.l2_cycles);
            cmp.values.entry(net.clone()).or_default().insert(*sat, v);
            by_sat
                .entry(*sat)
                .or_default()
                .insert(net.clone(), (v.0, v.1, e.level.max(r.level)));
        }
    }
    for (sat, values) in by_sat {
        if values.len() < 2 {
            continue;
        }
        cmp.counted += 1;
        let first = values.values().next().map(|v| (v.0, v.1));
        if values.values().all(|v| Some((v.0, v.1)) == first) {
            cmp.identical += 1;
        } else {
            cmp.exceptions.push(Exception {
                time: out.snapshot.time,
                sat,
                reference,
                closure_failure: failed.contains(&sat) || failed.contains(&reference),
                values,
            });
        }
    }
    cmp
}

/// What to evaluate.
#[derive(Debug, Clone, Default)]
pub struct Table1Options {
    pub engine: EngineOptions,
    /// Evaluate (and run the engine) only from / up to these times.
    pub start: Option<GpsTime>,
    pub end: Option<GpsTime>,
}

/// Per satellite, each `(∇δN L1, ∇δN L2)` seen and how often.
pub type ValueCounts = BTreeMap<Sat, BTreeMap<(i64, i64), usize>>;

/// The result of `eval table1`.
#[derive(Debug, Clone, Default)]
pub struct Table1 {
    pub networks: usize,
    pub epochs: usize,
    /// Epochs with at least one counted satellite.
    pub compared_epochs: usize,
    pub satellite_epochs: usize,
    pub identical: usize,
    pub exceptions: Vec<Exception>,
    /// Per network and satellite, each `(∇δN L1, ∇δN L2)` seen and how often.
    pub table: BTreeMap<String, ValueCounts>,
    /// Per epoch: (seconds since the first epoch, identical fraction).
    pub series: Vec<(f64, f64)>,
    /// (network, satellite, epoch) left out for their level status.
    pub excluded: usize,
    /// Closure failures reported by the leveling (L1 + wide lane).
    pub closure_failures: usize,
    /// Network-epochs at `Root`/`Leveled` status over all network-epochs.
    pub leveled_network_epochs: usize,
    pub network_epochs: usize,
}

impl Table1 {
    /// identical / satellite_epochs (`None` when nothing was compared).
    pub fn identical_fraction(&self) -> Option<f64> {
        (self.satellite_epochs > 0).then(|| self.identical as f64 / self.satellite_epochs as f64)
    }
}

/// Runs the engine over the recorded stations and compares the networks'
/// `∇δN` at every epoch. `hook` sees each epoch's network AR result before
/// the leveling (e.g. to inject a wrong fix).
pub fn evaluate(
    rec: &Recorded,
    truth: &Truth,
    opts: &Table1Options,
    hook: &mut dyn FnMut(&mut NetArEpoch),
) -> Result<Table1, RunError> {
    let mut engine: Engine = rec.engine(None, opts.engine.clone())?;
    let mut res = Table1 {
        networks: rec.networks.len(),
        ..Table1::default()
    };
    let mut t0: Option<GpsTime> = None;
    for (t, epochs) in rec.epochs(None) {
        if opts.start.is_some_and(|s| t.diff_s(s) < -1e-6)
            || opts.end.is_some_and(|e| t.diff_s(e) > 1e-6)
        {
            continue;
        }
        let out = engine.process_with(t, &epochs, hook);
        res.epochs += 1;
        let t0 = *t0.get_or_insert(t);
        res.closure_failures +=
            out.leveling_l1.closure_failures.len() + out.leveling_wide_lane.closure_failures.len();
        for s in out.summaries.values() {
            res.network_epochs += 1;
            if s.status != cnrtk_engine::leveling::NetworkStatus::Unleveled {
                res.leveled_network_epochs += 1;
            }
        }
        let cmp = compare_epoch(&out, truth, compared_level(opts.engine.leveling.mode));
        for (net, per) in &cmp.values {
            let row = res.table.entry(net.clone()).or_default();
            for (sat, v) in per {
                *row.entry(*sat).or_default().entry(*v).or_insert(0) += 1;
            }
        }
        if cmp.counted > 0 {
            res.compared_epochs += 1;
            res.series
                .push((t.diff_s(t0), cmp.identical as f64 / cmp.counted as f64));
        }
        res.satellite_epochs += cmp.counted;
        res.excluded += cmp.excluded;
        res.identical += cmp.identical;
        res.exceptions.extend(cmp.exceptions);
    }
    Ok(res)
}

/// The summary object (last stdout line).
pub fn summary_json(res: &Table1, leveling: LevelingMode) -> serde_json::Value {
    let explained = res.exceptions.iter().filter(|e| e.closure_failure).count();
    json!({
        "networks": res.networks,
        "satellite_epochs": res.satellite_epochs,
        "identical_fraction": res.identical_fraction(),
        "leveling": leveling_name(leveling),
        "epochs": res.epochs,
        "compared_epochs": res.compared_epochs,
        "identical": res.identical,
        "differing": res.exceptions.len(),
        "differing_with_closure_failure": res.exceptions.iter().filter(|e| e.closure_failure).count(),
        "excluded_below_level": res.excluded,
        "differing_unexplained": res.exceptions.len() - explained,
        "closure_failures": res.closure_failures,
        "leveled_network_epoch_fraction": if res.network_epochs > 0 {
            Some(res.leveled_network_epochs as f64 / res.network_epochs as f64)
        } else {
            None
        },
    })
}

fn leveling_name(m: LevelingMode) -> &'static str {
    match m {
        LevelingMode::On => "master",
        LevelingMode::Off => "off",
    }
}

/// Parses `--leveling master|off`.
pub fn leveling_option(a: &Args) -> Result<Option<LevelingMode>, EvalError> {
    match a.optional("leveling") {
        None => Ok(None),
        Some("master") => Ok(Some(LevelingMode::On)),
        Some("off") => Ok(Some(LevelingMode::Off)),
        Some(v) => Err(EvalError::BadOption {
            option: "leveling",
            value: v.to_string(),
            expected: "master or off",
        }),
    }
}

/// The evaluation window: `--start`/`--end` (GPST), else the scenario's,
/// shortened to `--duration-s` after its start when given.
pub fn window_options(
    a: &Args,
    scn: &Scenario,
) -> Result<(Option<GpsTime>, Option<GpsTime>), EvalError> {
    let start = super::time_option(a, "start")?.or(scn.start);
    let mut end = super::time_option(a, "end")?.or(scn.end);
    if let Some(v) = a.optional("duration-s") {
        let d: f64 = v
            .parse()
            .ok()
            .filter(|d: &f64| d.is_finite() && *d >= 0.0)
            .ok_or_else(|| EvalError::BadOption {
                option: "duration-s",
                value: v.to_string(),
                expected: "seconds (a non-negative number)",
            })?;
        let s = start.ok_or_else(|| EvalError::BadOption {
            option: "duration-s",
            value: v.to_string(),
            expected: "a --start (or a scenario start) to count from",
        })?;
        end = Some(s.add_s(d));
    }
    Ok((start, end))
}

/// Loads a scenario's stations for the window `start..=end` only.
pub fn load_window(
    scn: &Scenario,
    start: Option<GpsTime>,
    end: Option<GpsTime>,
) -> Result<Recorded, RunError> {
    let mut s = scn.clone();
    s.start = start;
    s.end = end;
    Ok(Recorded::load(&s)?)
}

/// The details list at most this many differing (satellite, epoch) (with
/// leveling off nearly all differ); `exceptions_total` counts them all.
pub const MAX_LISTED_EXCEPTIONS: usize = 100;

fn details_json(res: &Table1) -> serde_json::Value {
    let table: serde_json::Map<String, serde_json::Value> = res
        .table
        .iter()
        .map(|(net, per)| {
            let sats: serde_json::Map<String, serde_json::Value> = per
                .iter()
                .map(|(sat, vals)| {
                    let v: Vec<serde_json::Value> = vals
                        .iter()
                        .map(|((a, b), n)| json!({"l1_cycles": a, "l2_cycles": b, "epochs": n}))
                        .collect();
                    (sat.to_string(), serde_json::Value::Array(v))
                })
                .collect();
            (net.clone(), serde_json::Value::Object(sats))
        })
        .collect();
    let exceptions: Vec<serde_json::Value> = res
        .exceptions
        .iter()
        .take(MAX_LISTED_EXCEPTIONS)
        .map(|e| {
            let values: serde_json::Map<String, serde_json::Value> = e
                .values
                .iter()
                .map(|(n, (a, b, l))| {
                    (
                        n.clone(),
                        json!({"l1_cycles": a, "l2_cycles": b, "level": format!("{l:?}")}),
                    )
                })
                .collect();
            json!({
                "gps_week": e.time.week(),
                "tow_s": e.time.tow_s(),
                "sat": e.sat.to_string(),
                "reference": e.reference.to_string(),
                "closure_failure": e.closure_failure,
                "values": values,
            })
        })
        .collect();
    json!({
        "table": table,
        "exceptions_total": res.exceptions.len(),
        "exceptions": exceptions,
    })
}

/// The options this command takes (each `--NAME VALUE`); `cnrtk help`
/// names every one (tested).
pub const OPTIONS: &[&str] = &[
    "scenario",
    "truth",
    "leveling",
    "start",
    "end",
    "duration-s",
    "out",
];
/// Its switches (`--NAME`, no value).
pub const SWITCHES: &[&str] = &[];

/// `cnrtk eval table1 --scenario FILE [--truth FILE] [--leveling
/// master|off] [--start T] [--end T] [--duration-s S] [--out DIR]`.
pub fn run(args: &[String]) -> anyhow::Result<()> {
    let a = Args::parse(args, OPTIONS, SWITCHES)?;
    let scn = super::scenario_of(&a)?.ok_or_else(|| anyhow::anyhow!("missing --scenario"))?;
    let leveling = leveling_option(&a)?.unwrap_or(LevelingMode::On);
    let truth_path = match a.optional("truth") {
        Some(p) => PathBuf::from(p),
        None => scn
            .file
            .parent()
            .unwrap_or_else(|| Path::new("."))
            .join("truth.csv"),
    };
    let masters: BTreeSet<String> = scn.networks.iter().map(|n| n.master.clone()).collect();
    let truth = Truth::read(&truth_path, Some(&masters))?;
    let (start, end) = window_options(&a, &scn)?;
    let rec = load_window(&scn, start, end)?;
    let mut opts = Table1Options {
        start,
        end,
        ..Table1Options::default()
    };
    opts.engine.leveling.mode = leveling;
    let res = evaluate(&rec, &truth, &opts, &mut |_| {})?;
    let summary = summary_json(&res, leveling);
    if let Some(out) = OutDir::from_args(&a)? {
        let mut details = details_json(&res);
        details["summary"] = summary.clone();
        out.write_json("table1.json", &details)?;
        let pts: Vec<(f64, f64)> = res.series.iter().map(|(s, f)| (s / 3600.0, *f)).collect();
        let svg = line_chart(
            &format!(
                "Table 1: networks with identical master ∇δN (leveling {})",
                leveling_name(leveling)
            ),
            "time since start (h)",
            "identical fraction of satellites",
            &[Series::line("identical fraction", pts)],
        );
        out.write("table1.svg", svg.as_bytes())?;
    }
    super::print_summary(&summary);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn truth_file_is_read_by_column_name_and_filtered_by_receiver() {
        let dir = std::env::temp_dir().join(format!("cnrtk-truth-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("truth.csv");
        std::fs::write(
            &path,
            "sat,receiver,tow_s,gps_week,signal,ambiguity_cycles\n\
             G05,K01,352800.000,1575,1C,-12\n\
             G05,K02,352800.000,1575,2W,7\n",
        )
        .expect("write");
        let keep: BTreeSet<String> = ["K01".to_string()].into();
        let t = Truth::read(&path, Some(&keep)).expect("reads");
        let g05: Sat = "G05".parse().expect("sat");
        let t0 = GpsTime::new(1575, 352_800.0);
        assert_eq!(t.len(), 1);
        assert_eq!(
            t.ambiguity("K01", t0, g05, SignalCode::new('1', 'C')),
            Some(-12)
        );
        assert_eq!(t.ambiguity("K02", t0, g05, SignalCode::new('2', 'W')), None);
        std::fs::write(&path, "receiver,tow_s\nK01,1\n").expect("write");
        assert!(matches!(
            Truth::read(&path, None),
            Err(EvalError::Parse { line: 1, .. })
        ));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
