//! `cnrtk corrections --obs FILE --nav FILE[,FILE...] [--pos X,Y,Z]`: the
//! Compact RTK corrections (DESIGN §2.1) of a station with known
//! coordinates, one JSON line per epoch, satellite and signal:
//! `{"gps_week":..,"tow_s":..,"sat":"G05","signal":"1C","elevation_deg":..,
//! "azimuth_deg":..,"code_m":..,"phase_m":..,"ambiguity_cycles":..,
//! "slip":false,"tropo_m":..,"iode":..,"clock_m":..}` (`code_m`/`phase_m`
//! null when the signal has no pseudorange/phase; `tropo_m` the troposphere
//! model inside both corrections; `iode` the broadcast ephemeris used;
//! `clock_m` the epoch's receiver clock B̂ of the satellite's system).
//!
//! The default position is the header's APPROX POSITION XYZ plus ANTENNA:
//! DELTA H along the local up axis (and E/N), i.e. the antenna reference
//! point. Options: `--mask DEG` (default 5), `--systems` (default `G`),
//! `--start`/`--end` as for `cnrtk spp`. Uses
//! [`cnrtk_engine::correction::StationCorrector`].

use crate::args::Args;
use crate::rinex::obs::read_obs;
use crate::spp::{degrees_option, load_navigation, parse_systems, window};
use anyhow::{anyhow, bail, Result};
use cnrtk_engine::correction::{CorrectionOptions, StationCorrector};
use serde_json::json;
use std::io::Write;
use std::path::Path;

/// Parses `X,Y,Z` metres.
pub fn parse_pos(text: &str) -> Result<[f64; 3]> {
    let v: Vec<f64> = text
        .split(',')
        .map(|s| s.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| anyhow!("bad --pos {text:?}: expected X,Y,Z in metres"))?;
    match v[..] {
        [x, y, z] => Ok([x, y, z]),
        _ => bail!("bad --pos {text:?}: expected X,Y,Z in metres"),
    }
}

/// The options this command takes (each `--NAME VALUE`); `cnrtk help`
/// names every one (tested).
pub const OPTIONS: &[&str] = &["obs", "nav", "pos", "mask", "systems", "start", "end"];
/// Its switches (`--NAME`, no value).
pub const SWITCHES: &[&str] = &[];

/// Runs the command.
pub fn run(args: &[String]) -> Result<()> {
    let a = Args::parse(args, OPTIONS, SWITCHES)?;
    let obs_path = a.required("obs")?;
    let obs = read_obs(Path::new(obs_path))?;
    let nav = load_navigation(a.required("nav")?)?;
    let pos = match a.optional("pos") {
        Some(p) => parse_pos(p)?,
        None => obs
            .header
            .antenna_pos_ecef_m()
            .ok_or_else(|| anyhow!("{obs_path} has no APPROX POSITION XYZ; give --pos"))?,
    };
    let opts = CorrectionOptions {
        systems: parse_systems(a.optional("systems").unwrap_or("G"))?,
        elevation_mask_rad: degrees_option(&a, "mask", 5.0)?,
        ..CorrectionOptions::default()
    };
    let mut station = StationCorrector::new(pos, opts);
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    for epoch in window(&a, &obs.epochs)? {
        let corrections = station.process(epoch, &nav.store);
        for c in corrections {
            let clock = station.receiver_clocks_m().get(&c.sat.system).copied();
            let line = json!({
                "gps_week": c.time.week(),
                "tow_s": c.time.tow_s(),
                "sat": c.sat.to_string(),
                "signal": c.signal.to_string(),
                "elevation_deg": c.elevation_rad.to_degrees(),
                "azimuth_deg": c.azimuth_rad.to_degrees(),
                "code_m": c.code_m,
                "phase_m": c.phase_m,
                "ambiguity_cycles": c.ambiguity_cycles,
                "slip": c.slip,
                "tropo_m": c.tropo_m,
                "iode": c.iode,
                "clock_m": clock,
            });
            writeln!(out, "{line}")?;
        }
    }
    out.flush()?;
    Ok(())
}
