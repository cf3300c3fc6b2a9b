//! `cnrtk spp --obs FILE --nav FILE[,FILE...]`: single-point position of
//! every epoch of a RINEX observation file (DESIGN §4), one JSON line each:
//! `{"gps_week":..,"tow_s":..,"ecef_m":[x,y,z],"sats":n,"clock_m":..,
//! "pdop":..,"hdop":..,"vdop":..}` (`clock_m`: the GPS receiver clock c·dt_r,
//! or of the first system solved). Epochs without a solution print nothing;
//! a count goes to stderr.
//!
//! Options: `--mask DEG` elevation mask (default 15, as RTKLIB);
//! `--systems GREC..` (default `G`); `--no-iono` (no Klobuchar even if the
//! navigation file has parameters); `--no-tropo`; `--start`/`--end`
//! `YYYY-MM-DDTHH:MM:SS` GPST window (inclusive); `--sats` adds
//! `"sat_list":[{"sat","signal","azimuth_deg","elevation_deg","residual_m",
//! "iono_m","tropo_m","used"}]`. Uses
//! [`cnrtk_engine::spp::solve`].

use crate::args::Args;
use crate::dump::parse_date;
use crate::rinex::nav::read_nav;
use crate::rinex::obs::read_obs;
use anyhow::{anyhow, bail, Context, Result};
use cnrtk_engine::spp::{solve, SppOptions};
use cnrtk_gnss::atmosphere::KlobucharParams;
use cnrtk_gnss::ephemeris::store::EphemerisStore;
use cnrtk_gnss::{GpsTime, ObsEpoch, System};
use serde_json::json;
use std::io::Write;
use std::path::Path;

/// The navigation data of one or more files (`--nav a,b`).
#[derive(Debug)]
pub struct Navigation {
    pub store: EphemerisStore,
    pub klobuchar: Option<KlobucharParams>,
}

/// Reads comma-separated navigation files into one store.
pub fn load_navigation(list: &str) -> Result<Navigation> {
    let mut store = EphemerisStore::new();
    let mut klobuchar = None;
    for path in list.split(',').filter(|p| !p.is_empty()) {
        let nav = read_nav(Path::new(path))?;
        klobuchar = klobuchar.or(nav.klobuchar);
        for e in nav.ephemerides {
            store.insert(e);
        }
    }
    if store.is_empty() {
        bail!("no ephemerides in {list}");
    }
    Ok(Navigation { store, klobuchar })
}

/// Systems from letters, e.g. `GR`.
pub fn parse_systems(text: &str) -> Result<Vec<System>> {
    text.chars()
        .map(|c| System::from_letter(c).ok_or_else(|| anyhow!("unknown system letter {c:?}")))
        .collect()
}

/// A degree option, or its default.
pub fn degrees_option(args: &Args, name: &str, default_deg: f64) -> Result<f64> {
    match args.optional(name) {
        None => Ok(default_deg.to_radians()),
        Some(v) => {
            let d: f64 = v.parse().map_err(|_| anyhow!("bad --{name} {v:?}"))?;
            Ok(d.to_radians())
        }
    }
}

/// The epochs of the `--start`/`--end` window.
pub fn window<'a>(args: &Args, epochs: &'a [ObsEpoch]) -> Result<Vec<&'a ObsEpoch>> {
    let bound = |name: &str| -> Result<Option<GpsTime>> {
        args.optional(name)
            .map(|v| parse_date(v).with_context(|| format!("--{name}")))
            .transpose()
    };
    let (start, end) = (bound("start")?, bound("end")?);
    Ok(epochs
        .iter()
        .filter(|e| start.is_none_or(|s| e.time - s >= -1e-6))
        .filter(|e| end.is_none_or(|s| e.time - s <= 1e-6))
        .collect())
}

/// The options this command takes (each `--NAME VALUE`); `cnrtk help`
/// names every one (tested).
pub const OPTIONS: &[&str] = &["obs", "nav", "mask", "systems", "start", "end"];
/// Its switches (`--NAME`, no value).
pub const SWITCHES: &[&str] = &["no-iono", "no-tropo", "sats"];

/// Runs the command.
pub fn run(args: &[String]) -> Result<()> {
    let a = Args::parse(args, OPTIONS, SWITCHES)?;
    let obs = read_obs(Path::new(a.required("obs")?))?;
    let nav = load_navigation(a.required("nav")?)?;
    let opts = SppOptions {
        systems: parse_systems(a.optional("systems").unwrap_or("G"))?,
        elevation_mask_rad: degrees_option(&a, "mask", 15.0)?,
        klobuchar: if a.switch("no-iono") {
            None
        } else {
            nav.klobuchar
        },
        troposphere: !a.switch("no-tropo"),
        ..SppOptions::default()
    };
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let mut failed = 0usize;
    let mut last_pos: Option<[f64; 3]> = None;
    for epoch in window(&a, &obs.epochs)? {
        let o = SppOptions {
            initial_pos_ecef_m: last_pos,
            ..opts.clone()
        };
        let sol = match solve(epoch, &nav.store, &o) {
            Ok(s) => s,
            Err(_) => {
                failed += 1;
                continue;
            }
        };
        last_pos = Some(sol.pos_ecef_m);
        let clock = sol
            .clock_m
            .get(&System::Gps)
            .or_else(|| sol.clock_m.values().next())
            .copied();
        let mut line = json!({
            "gps_week": sol.time.week(),
            "tow_s": sol.time.tow_s(),
            "ecef_m": sol.pos_ecef_m,
            "sats": sol.used,
            "clock_m": clock,
            "pdop": sol.dop.pdop,
            "hdop": sol.dop.hdop,
            "vdop": sol.dop.vdop,
        });
        if a.switch("sats") {
            let sats: Vec<_> = sol
                .sats
                .iter()
                .map(|s| {
                    json!({
                        "sat": s.sat.to_string(),
                        "signal": s.code.to_string(),
                        "azimuth_deg": s.azimuth_rad.to_degrees(),
                        "elevation_deg": s.elevation_rad.to_degrees(),
                        "residual_m": s.residual_m,
                        "iono_m": s.iono_m,
                        "tropo_m": s.tropo_m,
                        "used": s.used,
                    })
                })
                .collect();
            line["sat_list"] = json!(sats);
        }
        writeln!(out, "{line}")?;
    }
    out.flush()?;
    if failed > 0 {
        eprintln!("cnrtk spp: {failed} epochs without a solution");
    }
    Ok(())
}
