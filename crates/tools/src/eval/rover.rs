//! `cnrtk eval rover` (DESIGN §6 figure 4): statistics of a rover's RTK
//! solution file against known coordinates.
//!
//! Input: an RTKLIB solution file (`.pos`, as written by `rnx2rtkp` and
//! `rtknavi`; RTKLIB 2.4.3 manual Appendix B.4 "solution file"): `%` header
//! lines, then one line per epoch. The last `%` line whose first word is a
//! time scale (`GPST`, `UTC`, `JST`) names the columns; from it the reader
//! takes the time scale and the position form — ECEF `x/y/z-ecef(m)`,
//! geodetic `latitude(deg)`/`longitude(deg)`/`height(m)`, or the same in
//! degrees, minutes and seconds (`latitude(d'")`). Times are either
//! `yyyy/mm/dd hh:mm:ss.sss` or `week tow`; fields may be separated by
//! spaces or commas. `Q` is RTKLIB's solution status: 1 fix, 2 float,
//! 3 SBAS, 4 DGPS, 5 single, 6 PPP.
//!
//! Truth: a fixed point (ECEF, e.g. a station's antenna reference point), or
//! a moving one — the simulator's `ID_track.csv`, linearly interpolated in
//! ECEF at the solution time, which RTKLIB gives in true GPST (receiver
//! clock removed), hence the track's `true_tow_s` column.
//!
//! Statistics, over the epochs at or after `from + skip_s` (the first
//! `skip_s` seconds are convergence and are left out; `from` defaults to the
//! first epoch) and up to `to`:
//! - errors in east/north/up at the truth point (WGS84, [`ecef_to_enu`]);
//! - `fix_rate` = fixed epochs (Q = 1) / solution epochs;
//! - `h_2drms_m` = 2·√(mean(e² + n²)) and `v_rms_m` = √(mean(u²)) over the
//!   **fixed** epochs (`null` without any), and the same over all epochs
//!   (`h_2drms_m_all`, `v_rms_m_all`);
//! - `fix_losses`: the times a fixed run ends before the data do — a fixed
//!   epoch followed by a non-fixed one, or by a missing epoch (the next
//!   solution more than 1.5 nominal intervals later, the interval being the
//!   median spacing of the solutions); `loss_epochs` lists the first epoch
//!   without a fix of each (the missing one's nominal time for a gap).

use super::{EvalError, OutDir};
use crate::args::Args;
use crate::plot::{line_chart, Series};
use cnrtk_gnss::coord::{ecef_to_enu, ecef_to_geodetic, geodetic_to_ecef, sub, Geodetic};
use cnrtk_gnss::time::Calendar;
use cnrtk_gnss::GpsTime;
use serde::Serialize;
use serde_json::json;
use std::path::{Path, PathBuf};

/// The time scale of a solution file's times.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimeScale {
    Gpst,
    Utc,
    /// UTC + 9 h.
    Jst,
}

/// How a solution file gives positions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PositionColumns {
    /// `x-ecef(m) y-ecef(m) z-ecef(m)`.
    Ecef,
    /// `latitude(deg) longitude(deg) height(m)` (ellipsoidal height).
    LlhDegrees,
    /// `latitude(d'") longitude(d'") height(m)`: each angle as `d m s`.
    LlhDms,
}

/// RTKLIB solution status Q = 1.
pub const Q_FIX: u8 = 1;
/// RTKLIB solution status Q = 2.
pub const Q_FLOAT: u8 = 2;

/// One solution epoch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PosEpoch {
    /// GPST (converted from UTC/JST when the file uses those).
    pub time: GpsTime,
    pub pos_ecef_m: [f64; 3],
    /// Solution status (1 fix, 2 float, 5 single...).
    pub q: u8,
    /// Satellites used.
    pub ns: u32,
}

/// A parsed solution file.
#[derive(Debug, Clone, PartialEq)]
pub struct PosFile {
    pub time_scale: TimeScale,
    pub columns: PositionColumns,
    /// Epochs in file order.
    pub epochs: Vec<PosEpoch>,
}

/// Reads an RTKLIB solution file.
pub fn read_pos(path: &Path) -> Result<PosFile, EvalError> {
    let bytes = std::fs::read(path).map_err(|source| EvalError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let text = String::from_utf8_lossy(&bytes);
    parse_pos(&text, path)
}

fn tokens(line: &str) -> Vec<&str> {
    line.split(|c: char| c.is_whitespace() || c == ',')
        .filter(|t| !t.is_empty())
        .collect()
}

/// Parses solution-file text; `file` names it in errors.
pub fn parse_pos(text: &str, file: &Path) -> Result<PosFile, EvalError> {
    let perr = |line: usize, message: String| EvalError::Parse {
        file: file.to_path_buf(),
        line,
        message,
    };
    let mut format: Option<(TimeScale, PositionColumns)> = None;
    let mut epochs = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let n = i + 1;
        let line = raw.trim();
        if line.is_empty() {
            continue;
        }
        if let Some(head) = line.strip_prefix('%') {
            let t = tokens(head);
            let scale = match t.first().copied() {
                Some("GPST") => TimeScale::Gpst,
                Some("UTC") => TimeScale::Utc,
                Some("JST") => TimeScale::Jst,
                _ => continue,
            };
            let columns = if head.contains("x-ecef") {
                PositionColumns::Ecef
            } else if head.contains("latitude(deg)") {
                PositionColumns::LlhDegrees
            } else if head.contains("latitude(d") {
                PositionColumns::LlhDms
            } else {
                return Err(EvalError::UnsupportedColumns {
                    file: file.to_path_buf(),
                    header: line.to_string(),
                });
            };
            format = Some((scale, columns));
            continue;
        }
        let Some((scale, columns)) = format else {
            return Err(EvalError::NoPosHeader {
                file: file.to_path_buf(),
            });
        };
        let t = tokens(line);
        let npos = match columns {
            PositionColumns::LlhDms => 7,
            _ => 3,
        };
        if t.len() < 2 + npos + 2 {
            return Err(perr(
                n,
                format!(
                    "{} fields, expected at least {} (time, position, Q, ns)",
                    t.len(),
                    2 + npos + 2
                ),
            ));
        }
        let time = parse_time(t[0], t[1], scale).ok_or_else(|| {
            perr(
                n,
                format!(
                    "bad time {:?}: expected yyyy/mm/dd hh:mm:ss.sss or week tow",
                    format!("{} {}", t[0], t[1])
                ),
            )
        })?;
        let num = |k: usize| -> Result<f64, EvalError> {
            t[k].parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| perr(n, format!("field {}: {:?} is not a number", k + 1, t[k])))
        };
        let pos_ecef_m = match columns {
            PositionColumns::Ecef => [num(2)?, num(3)?, num(4)?],
            PositionColumns::LlhDegrees => {
                let (lat, lon, h) = (num(2)?, num(3)?, num(4)?);
                if lat.abs() > 90.0 || lon.abs() > 360.0 {
                    return Err(perr(
                        n,
                        format!("latitude {lat} / longitude {lon} out of range"),
                    ));
                }
                geodetic_to_ecef(Geodetic::from_degrees(lat, lon, h))
            }
            PositionColumns::LlhDms => {
                let dms = |k: usize| -> Result<f64, EvalError> {
                    let (d, m, s) = (num(k)?, num(k + 1)?, num(k + 2)?);
                    if !(0.0..60.0).contains(&m) || !(0.0..60.0).contains(&s) {
                        return Err(perr(n, format!("bad angle {d} {m} {s}")));
                    }
                    let sign = if t[k].starts_with('-') { -1.0 } else { 1.0 };
                    Ok(sign * (d.abs() + m / 60.0 + s / 3600.0))
                };
                let (lat, lon, h) = (dms(2)?, dms(5)?, num(8)?);
                if lat.abs() > 90.0 || lon.abs() > 360.0 {
                    return Err(perr(
                        n,
                        format!("latitude {lat} / longitude {lon} out of range"),
                    ));
                }
                geodetic_to_ecef(Geodetic::from_degrees(lat, lon, h))
            }
        };
        let qk = 2 + npos;
        let q = t[qk]
            .parse::<u8>()
            .ok()
            .filter(|q| (1..=7).contains(q))
            .ok_or_else(|| perr(n, format!("Q {:?} is not a solution status 1..7", t[qk])))?;
        let ns = t[qk + 1]
            .parse::<u32>()
            .map_err(|_| perr(n, format!("ns {:?} is not a satellite count", t[qk + 1])))?;
        epochs.push(PosEpoch {
            time,
            pos_ecef_m,
            q,
            ns,
        });
    }
    let Some((time_scale, columns)) = format else {
        return Err(EvalError::NoPosHeader {
            file: file.to_path_buf(),
        });
    };
    Ok(PosFile {
        time_scale,
        columns,
        epochs,
    })
}

/// `yyyy/mm/dd hh:mm:ss.sss` or `week tow` in `scale`, as GPST.
fn parse_time(a: &str, b: &str, scale: TimeScale) -> Option<GpsTime> {
    let t = if a.contains('/') {
        let d: Vec<&str> = a.split('/').collect();
        let c: Vec<&str> = b.split(':').collect();
        if d.len() != 3 || c.len() != 3 {
            return None;
        }
        let second: f64 = c[2].parse().ok()?;
        let (hour, minute): (u32, u32) = (c[0].parse().ok()?, c[1].parse().ok()?);
        if hour > 23 || minute > 59 || !(0.0..61.0).contains(&second) {
            return None;
        }
        let cal = Calendar::new(
            d[0].parse().ok()?,
            d[1].parse().ok()?,
            d[2].parse().ok()?,
            hour,
            minute,
            second,
        );
        GpsTime::from_calendar(cal).ok()?
    } else {
        let week: i32 = a.parse().ok()?;
        let tow: f64 = b.parse().ok()?;
        if !(0..10_000).contains(&week) || !(0.0..604_800.0).contains(&tow) {
            return None;
        }
        GpsTime::new(week, tow)
    };
    match scale {
        TimeScale::Gpst => Some(t),
        // Read as a calendar in that scale, then converted.
        TimeScale::Utc => GpsTime::from_utc(t.to_calendar()).ok(),
        TimeScale::Jst => GpsTime::from_utc(t.add_s(-9.0 * 3600.0).to_calendar()).ok(),
    }
}

/// A moving truth: ECEF positions at true GPST, increasing.
#[derive(Debug, Clone, PartialEq)]
pub struct Track {
    points: Vec<(GpsTime, [f64; 3])>,
    max_gap_s: f64,
}

impl Track {
    /// From points in any order.
    pub fn new(mut points: Vec<(GpsTime, [f64; 3])>) -> Track {
        points.sort_by(|a, b| a.0.diff_s(b.0).total_cmp(&0.0));
        let mut d: Vec<f64> = points
            .windows(2)
            .map(|w| w[1].0.diff_s(w[0].0))
            .filter(|d| *d > 0.0)
            .collect();
        d.sort_by(f64::total_cmp);
        let median = d.get(d.len() / 2).copied().unwrap_or(1.0);
        Track {
            points,
            max_gap_s: 3.0 * median,
        }
    }

    /// The position at `t`, linearly interpolated between the two
    /// neighbouring points (`None` outside the track or across a gap of
    /// more than three nominal intervals).
    pub fn at(&self, t: GpsTime) -> Option<[f64; 3]> {
        let i = self.points.partition_point(|p| p.0.diff_s(t) <= 0.0);
        let tol = 1e-6;
        if i == 0 {
            let (t0, p0) = self.points.first()?;
            return (t0.diff_s(t).abs() < tol).then_some(*p0);
        }
        let (ta, pa) = self.points[i - 1];
        if ta.diff_s(t).abs() < tol {
            return Some(pa);
        }
        let (tb, pb) = *self.points.get(i)?;
        let span = tb.diff_s(ta);
        if span > self.max_gap_s || span <= 0.0 {
            return None;
        }
        let f = t.diff_s(ta) / span;
        Some([
            pa[0] + f * (pb[0] - pa[0]),
            pa[1] + f * (pb[1] - pa[1]),
            pa[2] + f * (pb[2] - pa[2]),
        ])
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether the track has no point.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
}

/// Reads a `cnrtk sim` vehicle track (`ID_track.csv`: `gps_week, tow_s,
/// true_tow_s, ..., x_m, y_m, z_m, ...`), positions at the true time.
pub fn read_track(path: &Path) -> Result<Track, EvalError> {
    let text = std::fs::read_to_string(path).map_err(|source| EvalError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let perr = |line: usize, message: String| EvalError::Parse {
        file: path.to_path_buf(),
        line,
        message,
    };
    let mut lines = text.lines().enumerate();
    let head: Vec<&str> = lines
        .next()
        .map(|(_, l)| l.split(',').map(str::trim).collect())
        .unwrap_or_default();
    let col = |name: &str| {
        head.iter()
            .position(|h| *h == name)
            .ok_or_else(|| perr(1, format!("no column {name:?} in the header")))
    };
    let (cw, ct, ctrue) = (col("gps_week")?, col("tow_s")?, col("true_tow_s").ok());
    let (cx, cy, cz) = (col("x_m")?, col("y_m")?, col("z_m")?);
    let mut points = Vec::new();
    for (i, line) in lines {
        if line.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        let get = |k: usize| -> Result<f64, EvalError> {
            f.get(k)
                .and_then(|v| v.parse::<f64>().ok())
                .filter(|v| v.is_finite())
                .ok_or_else(|| perr(i + 1, format!("column {} is not a number", k + 1)))
        };
        let week = get(cw)?;
        if week.fract() != 0.0 || !(0.0..10_000.0).contains(&week) {
            return Err(perr(i + 1, format!("bad gps_week {week}")));
        }
        let epoch = GpsTime::new(week as i32, get(ct)?);
        let t = match ctrue {
            Some(c) => GpsTime::nearest_with_tow(get(c)?, epoch),
            None => epoch,
        };
        points.push((t, [get(cx)?, get(cy)?, get(cz)?]));
    }
    if points.is_empty() {
        return Err(perr(1, "no track points".into()));
    }
    Ok(Track::new(points))
}

/// What the solution is compared with.
#[derive(Debug, Clone, PartialEq)]
pub enum Truth {
    /// A known fixed point, ECEF metres.
    Fixed([f64; 3]),
    /// A known moving point.
    Track(Track),
}

impl Truth {
    fn at(&self, t: GpsTime) -> Option<[f64; 3]> {
        match self {
            Truth::Fixed(p) => Some(*p),
            Truth::Track(tr) => tr.at(t),
        }
    }
}

/// Which epochs count.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RoverOptions {
    /// Start of the evaluation (default: the first solution epoch).
    pub from: Option<GpsTime>,
    /// End, inclusive.
    pub to: Option<GpsTime>,
    /// Convergence time after `from` left out of the statistics, seconds.
    pub skip_s: f64,
}

/// The error of one solution epoch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpochError {
    pub time: GpsTime,
    pub q: u8,
    pub ns: u32,
    /// East, north, up error at the truth point, metres.
    pub enu_m: [f64; 3],
    /// Inside the statistics (after the convergence time).
    pub counted: bool,
}

impl EpochError {
    /// Horizontal error, metres.
    pub fn horizontal_m(&self) -> f64 {
        self.enu_m[0].hypot(self.enu_m[1])
    }
}

/// The summary of `cnrtk eval rover` (see the module notes for each figure).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RoverStats {
    pub fix_rate: f64,
    pub h_2drms_m: Option<f64>,
    pub v_rms_m: Option<f64>,
    pub fix_losses: usize,
    /// Solution epochs in the statistics.
    pub epochs: usize,
    pub fixed_epochs: usize,
    pub float_epochs: usize,
    /// Q other than fix and float (single, DGPS...).
    pub other_epochs: usize,
    /// Nominal epochs without a solution between the first and last counted one.
    pub missing_epochs: usize,
    /// Epochs left out as convergence.
    pub skipped_epochs: usize,
    /// Epochs without truth (outside a track).
    pub no_truth_epochs: usize,
    /// Median spacing of the solutions, seconds.
    pub interval_s: f64,
    /// First epoch without a fix of each loss, GPST calendar.
    pub loss_epochs: Vec<String>,
    pub h_2drms_m_fixed: Option<f64>,
    pub v_rms_m_fixed: Option<f64>,
    pub h_2drms_m_all: Option<f64>,
    pub v_rms_m_all: Option<f64>,
    /// Mean east, north, up error of the fixed epochs.
    pub enu_mean_m_fixed: Option<[f64; 3]>,
    pub h_max_m_fixed: Option<f64>,
    /// First counted epoch, GPST calendar.
    pub first_epoch: Option<String>,
    pub last_epoch: Option<String>,
}

fn stats_of(errs: &[&EpochError]) -> (Option<f64>, Option<f64>) {
    if errs.is_empty() {
        return (None, None);
    }
    let n = errs.len() as f64;
    let h2: f64 = errs
        .iter()
        .map(|e| e.enu_m[0].powi(2) + e.enu_m[1].powi(2))
        .sum::<f64>()
        / n;
    let v2: f64 = errs.iter().map(|e| e.enu_m[2].powi(2)).sum::<f64>() / n;
    (Some(2.0 * h2.sqrt()), Some(v2.sqrt()))
}

fn median_spacing_s(times: &[GpsTime]) -> f64 {
    let mut d: Vec<f64> = times
        .windows(2)
        .map(|w| w[1].diff_s(w[0]))
        .filter(|d| *d > 1e-6)
        .collect();
    d.sort_by(f64::total_cmp);
    d.get(d.len() / 2).copied().unwrap_or(1.0)
}

/// The GPST calendar string of a time (`2010-03-18T07:20:00.000`).
pub fn calendar_string(t: GpsTime) -> String {
    // Rounded to the millisecond first, so 01:59:59.9999995 reads 02:00:00.000.
    GpsTime::new(t.week(), (t.tow_s() * 1000.0).round() / 1000.0)
        .to_calendar()
        .to_string()
}

/// Compares every solution epoch with the truth and summarises.
pub fn evaluate(
    pos: &PosFile,
    truth: &Truth,
    opts: &RoverOptions,
    file: &Path,
) -> Result<(RoverStats, Vec<EpochError>), EvalError> {
    let mut sols: Vec<PosEpoch> = pos
        .epochs
        .iter()
        .filter(|e| opts.from.is_none_or(|f| e.time.diff_s(f) >= -1e-6))
        .filter(|e| opts.to.is_none_or(|t| e.time.diff_s(t) <= 1e-6))
        .copied()
        .collect();
    sols.sort_by(|a, b| a.time.diff_s(b.time).total_cmp(&0.0));
    let Some(first) = sols.first() else {
        return Err(EvalError::NoEpochs {
            file: file.to_path_buf(),
            what: " in the time window".into(),
        });
    };
    let start = opts.from.unwrap_or(first.time).add_s(opts.skip_s);
    let mut errors = Vec::with_capacity(sols.len());
    let mut no_truth = 0;
    for s in &sols {
        let Some(t) = truth.at(s.time) else {
            no_truth += 1;
            continue;
        };
        let enu_m = ecef_to_enu(ecef_to_geodetic(t), sub(s.pos_ecef_m, t));
        errors.push(EpochError {
            time: s.time,
            q: s.q,
            ns: s.ns,
            enu_m,
            counted: s.time.diff_s(start) >= -1e-6,
        });
    }
    let counted: Vec<&EpochError> = errors.iter().filter(|e| e.counted).collect();
    if counted.is_empty() {
        return Err(EvalError::NoEpochs {
            file: file.to_path_buf(),
            what: format!(
                " with truth after the {} s convergence time ({} solutions in the window)",
                opts.skip_s,
                sols.len()
            ),
        });
    }
    let times: Vec<GpsTime> = sols.iter().map(|s| s.time).collect();
    // Solutions in true GPST are a receiver clock off the nominal grid.
    let interval_s = ((median_spacing_s(&times) * 1000.0).round() / 1000.0).max(1e-3);
    let fixed: Vec<&EpochError> = counted.iter().copied().filter(|e| e.q == Q_FIX).collect();
    let float_epochs = counted.iter().filter(|e| e.q == Q_FLOAT).count();
    // Fix losses and missing epochs over the counted solutions (truth or not).
    let mut loss_epochs = Vec::new();
    let mut missing = 0usize;
    let counted_sols: Vec<&PosEpoch> = sols
        .iter()
        .filter(|s| s.time.diff_s(start) >= -1e-6)
        .collect();
    for w in counted_sols.windows(2) {
        let (a, b) = (w[0], w[1]);
        let gap = b.time.diff_s(a.time);
        let gapped = gap > 1.5 * interval_s;
        if gapped {
            missing += ((gap / interval_s).round() as usize).saturating_sub(1);
        }
        if a.q == Q_FIX && (gapped || b.q != Q_FIX) {
            let at = if gapped {
                a.time.add_s(interval_s)
            } else {
                b.time
            };
            loss_epochs.push(calendar_string(at));
        }
    }
    let (h_fix, v_fix) = stats_of(&fixed);
    let (h_all, v_all) = stats_of(&counted);
    let enu_mean = (!fixed.is_empty()).then(|| {
        let n = fixed.len() as f64;
        let mut m = [0.0; 3];
        for e in &fixed {
            for (mk, ek) in m.iter_mut().zip(e.enu_m) {
                *mk += ek / n;
            }
        }
        m
    });
    let stats = RoverStats {
        fix_rate: fixed.len() as f64 / counted.len() as f64,
        h_2drms_m: h_fix,
        v_rms_m: v_fix,
        fix_losses: loss_epochs.len(),
        epochs: counted.len(),
        fixed_epochs: fixed.len(),
        float_epochs,
        other_epochs: counted.len() - fixed.len() - float_epochs,
        missing_epochs: missing,
        skipped_epochs: errors.len() - counted.len(),
        no_truth_epochs: no_truth,
        interval_s,
        loss_epochs,
        h_2drms_m_fixed: h_fix,
        v_rms_m_fixed: v_fix,
        h_2drms_m_all: h_all,
        v_rms_m_all: v_all,
        enu_mean_m_fixed: enu_mean,
        h_max_m_fixed: fixed.iter().map(|e| e.horizontal_m()).reduce(f64::max),
        first_epoch: counted.first().map(|e| calendar_string(e.time)),
        last_epoch: counted.last().map(|e| calendar_string(e.time)),
    };
    Ok((stats, errors))
}

/// The per-epoch details as JSON.
pub fn details_json(stats: &RoverStats, errors: &[EpochError]) -> serde_json::Value {
    let epochs: Vec<serde_json::Value> = errors
        .iter()
        .map(|e| {
            json!({
                "time": calendar_string(e.time),
                "gps_week": e.time.week(),
                "tow_s": e.time.tow_s(),
                "q": e.q,
                "ns": e.ns,
                "e_m": e.enu_m[0],
                "n_m": e.enu_m[1],
                "u_m": e.enu_m[2],
                "h_m": e.horizontal_m(),
                "counted": e.counted,
            })
        })
        .collect();
    json!({ "summary": stats, "epochs": epochs })
}

/// The SVG plot of the horizontal error over time, coloured by fix state.
pub fn horizontal_error_svg(errors: &[EpochError], title: &str) -> String {
    let Some(t0) = errors.first().map(|e| e.time) else {
        return line_chart(title, "time (min)", "horizontal error (m)", &[]);
    };
    let pick = |f: &dyn Fn(u8) -> bool| -> Vec<(f64, f64)> {
        errors
            .iter()
            .filter(|e| f(e.q))
            .map(|e| (e.time.diff_s(t0) / 60.0, e.horizontal_m()))
            .collect()
    };
    let series = [
        Series::scatter("fix (Q=1)", pick(&|q| q == Q_FIX)).with_color("#1a9850"),
        Series::scatter("float (Q=2)", pick(&|q| q == Q_FLOAT)).with_color("#fdae61"),
        Series::scatter("other (Q>2)", pick(&|q| q > Q_FLOAT)).with_color("#d73027"),
    ];
    line_chart(
        title,
        &format!("minutes since {} GPST", calendar_string(t0)),
        "horizontal error (m)",
        &series,
    )
}

fn parse_xyz(v: &str) -> Result<[f64; 3], EvalError> {
    let bad = || EvalError::BadOption {
        option: "ref",
        value: v.to_string(),
        expected: "X,Y,Z in ECEF metres",
    };
    let p: Vec<f64> = v
        .split(',')
        .map(|s| s.trim().parse::<f64>().map_err(|_| bad()))
        .collect::<Result<_, _>>()?;
    match p.as_slice() {
        [x, y, z] if p.iter().all(|c| c.is_finite()) => Ok([*x, *y, *z]),
        _ => Err(bad()),
    }
}

/// The options this command takes (each `--NAME VALUE`); `cnrtk help`
/// names every one (tested).
pub const OPTIONS: &[&str] = &[
    "pos",
    "ref",
    "ref-track",
    "scenario",
    "from",
    "to",
    "skip-s",
    "out",
];
/// Its switches (`--NAME`, no value).
pub const SWITCHES: &[&str] = &[];

/// `cnrtk eval rover --pos FILE.pos [--ref X,Y,Z | --ref-track TRACK.csv |
/// --scenario FILE] [--from T] [--to T] [--skip-s S] [--out DIR]`.
pub fn run(args: &[String]) -> anyhow::Result<()> {
    let a = Args::parse(args, OPTIONS, SWITCHES)?;
    let pos_path = PathBuf::from(a.required("pos")?);
    let scn = super::scenario_of(&a)?;
    let given = ["ref", "ref-track", "scenario"]
        .iter()
        .filter(|o| a.optional(o).is_some())
        .count();
    if given != 1 {
        anyhow::bail!("give exactly one of --ref X,Y,Z, --ref-track TRACK.csv, --scenario FILE");
    }
    let (truth, truth_name) = if let Some(r) = a.optional("ref") {
        (Truth::Fixed(parse_xyz(r)?), format!("point {r}"))
    } else if let Some(t) = a.optional("ref-track") {
        (
            Truth::Track(read_track(Path::new(t))?),
            format!("track {t}"),
        )
    } else {
        let s = scn.as_ref().ok_or_else(|| anyhow::anyhow!("no scenario"))?;
        let (id, p) = super::user_position_ecef_m(s)?;
        (Truth::Fixed(p), format!("station {id}"))
    };
    let mut opts = RoverOptions {
        from: super::time_option(&a, "from")?,
        to: super::time_option(&a, "to")?,
        skip_s: 0.0,
    };
    if let Some(s) = scn.as_ref() {
        opts.from = opts.from.or(s.start);
        opts.to = opts.to.or(s.end);
    }
    if let Some(v) = a.optional("skip-s") {
        opts.skip_s = v
            .parse::<f64>()
            .ok()
            .filter(|s| s.is_finite() && *s >= 0.0)
            .ok_or_else(|| EvalError::BadOption {
                option: "skip-s",
                value: v.to_string(),
                expected: "seconds ≥ 0",
            })?;
    }
    let pos = read_pos(&pos_path)?;
    let (stats, errors) = evaluate(&pos, &truth, &opts, &pos_path)?;
    if let Some(out) = OutDir::from_args(&a)? {
        out.write_json("rover.json", &details_json(&stats, &errors))?;
        let title = format!(
            "{}: horizontal error against {truth_name}",
            pos_path
                .file_name()
                .map_or_else(String::new, |n| n.to_string_lossy().into_owned())
        );
        out.write(
            "rover_h_error.svg",
            horizontal_error_svg(&errors, &title).as_bytes(),
        )?;
    }
    super::print_summary(&serde_json::to_value(&stats)?);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn epoch(tow: f64, q: u8) -> PosEpoch {
        PosEpoch {
            time: GpsTime::new(1575, tow),
            pos_ecef_m: [4776835.0, 202619.0, 4207574.0],
            q,
            ns: 8,
        }
    }

    fn file(epochs: Vec<PosEpoch>) -> PosFile {
        PosFile {
            time_scale: TimeScale::Gpst,
            columns: PositionColumns::Ecef,
            epochs,
        }
    }

    #[test]
    fn counts_a_missing_epoch_inside_a_fixed_run_as_a_loss() {
        let qs = [2, 1, 1, 0, 1, 1, 2, 1];
        let epochs = qs
            .iter()
            .enumerate()
            .filter(|(_, q)| **q != 0)
            .map(|(i, q)| epoch(1000.0 + 30.0 * i as f64, *q))
            .collect();
        let truth = Truth::Fixed([4776835.0, 202619.0, 4207574.0]);
        let (s, _) = evaluate(
            &file(epochs),
            &truth,
            &RoverOptions::default(),
            Path::new("x"),
        )
        .expect("stats");
        assert_eq!(s.epochs, 7);
        assert_eq!(s.fixed_epochs, 5);
        assert_eq!(s.missing_epochs, 1);
        assert_eq!(s.fix_losses, 2, "{:?}", s.loss_epochs);
        assert_eq!(s.h_2drms_m, Some(0.0));
    }

    #[test]
    fn skip_leaves_out_the_convergence_epochs() {
        let epochs = (0..10)
            .map(|i| epoch(30.0 * f64::from(i), if i < 4 { 2 } else { 1 }))
            .collect();
        let truth = Truth::Fixed([4776835.0, 202619.0, 4207574.0]);
        let opts = RoverOptions {
            skip_s: 120.0,
            ..RoverOptions::default()
        };
        let (s, _) = evaluate(&file(epochs), &truth, &opts, Path::new("x")).expect("stats");
        assert_eq!((s.epochs, s.fixed_epochs, s.skipped_epochs), (6, 6, 4));
        assert_eq!(s.fix_rate, 1.0);
    }

    #[test]
    fn reads_negative_dms_angles_and_utc_times() {
        let text =
            "%  UTC                     latitude(d'\")   longitude(d'\")  height(m)   Q  ns\n\
                    2010/03/18 05:59:45.000  -0 30 00.00000  -122 15 36.00000   10.0000   1   7\n";
        let f = parse_pos(text, Path::new("t.pos")).expect("parses");
        assert_eq!(
            (f.time_scale, f.columns),
            (TimeScale::Utc, PositionColumns::LlhDms)
        );
        let e = f.epochs[0];
        // 2010: GPST = UTC + 15 s.
        assert_eq!(e.time, GpsTime::new(1575, 4.0 * 86_400.0 + 6.0 * 3600.0));
        let g = ecef_to_geodetic(e.pos_ecef_m);
        assert!((g.lat_rad.to_degrees() + 0.5).abs() < 1e-9);
        assert!((g.lon_rad.to_degrees() + 122.26).abs() < 1e-9);
        assert!((g.height_m - 10.0).abs() < 1e-6);
        assert_eq!((e.q, e.ns), (1, 7));
    }

    #[test]
    fn calendar_strings_round_to_the_millisecond() {
        let t = GpsTime::new(1575, 4.0 * 86_400.0 + 2.0 * 3600.0 - 4.9e-7);
        assert_eq!(calendar_string(t), "2010-03-18T02:00:00.000");
    }

    #[test]
    fn track_interpolates_linearly_and_refuses_outside() {
        let t0 = GpsTime::new(1575, 100.0);
        let tr = Track::new(vec![
            (t0, [0.0, 0.0, 0.0]),
            (t0.add_s(1.0), [10.0, 0.0, 0.0]),
            (t0.add_s(2.0), [10.0, 20.0, 0.0]),
        ]);
        assert_eq!(tr.at(t0.add_s(0.25)), Some([2.5, 0.0, 0.0]));
        assert_eq!(tr.at(t0.add_s(1.5)), Some([10.0, 10.0, 0.0]));
        assert_eq!(tr.at(t0.add_s(2.0)), Some([10.0, 20.0, 0.0]));
        assert_eq!(tr.at(t0.add_s(2.5)), None);
        assert_eq!(tr.at(t0.add_s(-0.5)), None);
    }
}
