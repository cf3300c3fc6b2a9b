//! `cnrtk eval <figure>`: the figures of DESIGN §6 (issue #6 item 3), each a
//! subcommand that prints **one JSON summary object as its last line of
//! stdout** (the contract of DESIGN §4) and, with `--out DIR`, writes its
//! details there as JSON and SVG ([`crate::plot`]).
//!
//! This module holds what every figure shares: the dispatch on the figure
//! name, the error type, reading the scenario and the known position of one
//! of its stations (the `[user] station` of DESIGN §4: `position_ecef_m`,
//! else the RINEX header's antenna reference point — APPROX POSITION XYZ
//! plus ANTENNA: DELTA H/E/N, RINEX 2.11 §5.2 / 3.04 Table A2 — else the
//! first RTCM 1005/1006 of a recording, DF025–DF028), the `--out` folder and
//! the summary line. Each figure lives in its own module: [`table1`],
//! [`boundary`], [`predicted`], [`rover`].

pub mod boundary;
pub mod predicted;
pub mod rover;
pub mod table1;

use crate::args::Args;
use crate::rinex::obs::parse_obs;
use crate::rinex::{read_text, RinexError};
use crate::scenario::{self, Scenario, ScenarioError, StationSource};
use cnrtk_proto::message::{DecodedItem, Message, RtcmDecoder, TimeReference};
use cnrtk_proto::station::StationMessage;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Errors of the evaluations.
#[derive(Debug, Error)]
pub enum EvalError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error(transparent)]
    Rinex(#[from] RinexError),
    #[error("{file}:{line}: {message}")]
    Parse {
        file: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{file}: no column header line (\"%  GPST ...\", \"%  UTC ...\"): not an RTKLIB solution file with header")]
    NoPosHeader { file: PathBuf },
    #[error("{file}: unsupported position columns in {header:?} (give x/y/z-ecef or latitude/longitude/height output)")]
    UnsupportedColumns { file: PathBuf, header: String },
    #[error("{file}: no solution epochs{what}")]
    NoEpochs { file: PathBuf, what: String },
    #[error("{file}: no [user] station to evaluate against (or give --ref / --ref-track)")]
    NoUser { file: PathBuf },
    #[error("station {station}: no known position (give position_ecef_m in the scenario)")]
    NoPosition { station: String },
    #[error("station {station} is not in the scenario")]
    UnknownStation { station: String },
    #[error("bad --{option} {value:?}: {expected}")]
    BadOption {
        option: &'static str,
        value: String,
        expected: &'static str,
    },
}

/// The figures `cnrtk eval` knows.
pub const FIGURES: [&str; 4] = ["table1", "boundary", "predicted", "rover"];

/// `cnrtk eval <figure> ...`: dispatches on the figure name.
pub fn run(args: &[String]) -> anyhow::Result<()> {
    let Some(figure) = args.first() else {
        anyhow::bail!("give a figure: {}", FIGURES.join(", "));
    };
    let rest = &args[1..];
    match figure.as_str() {
        "rover" => rover::run(rest),
        "table1" => table1::run(rest),
        "boundary" => boundary::run(rest),
        "predicted" => predicted::run(rest),
        other => anyhow::bail!(
            "unknown figure {other:?}: give one of {}",
            FIGURES.join(", ")
        ),
    }
}

/// Loads the scenario named by `--scenario`, if given.
pub fn scenario_of(a: &Args) -> Result<Option<Scenario>, EvalError> {
    match a.optional("scenario") {
        Some(f) => Ok(Some(scenario::load(Path::new(f))?)),
        None => Ok(None),
    }
}

/// The known antenna reference point of station `id` of a scenario, ECEF
/// metres (see the module notes for where it comes from).
pub fn station_position_ecef_m(scn: &Scenario, id: &str) -> Result<[f64; 3], EvalError> {
    let st = scn.station(id).ok_or_else(|| EvalError::UnknownStation {
        station: id.to_string(),
    })?;
    if let Some(p) = st.position_ecef_m {
        return Ok(p);
    }
    let none = || EvalError::NoPosition {
        station: id.to_string(),
    };
    match &st.source {
        StationSource::Rinex(path) => {
            let text = read_text(path)?;
            // The header alone: everything up to END OF HEADER.
            let end = text
                .find("END OF HEADER")
                .and_then(|i| text[i..].find('\n').map(|j| i + j + 1))
                .unwrap_or(text.len());
            let f = parse_obs(&text[..end], path)?;
            f.header.antenna_pos_ecef_m().ok_or_else(none)
        }
        StationSource::Rtcm(path) => {
            let bytes = std::fs::read(path).map_err(|source| EvalError::Io {
                path: path.clone(),
                source,
            })?;
            let reference = match scn.start {
                Some(t) => TimeReference::Known(t),
                None => TimeReference::Guess(cnrtk_gnss::GpsTime::new(2000, 0.0)),
            };
            let mut dec = RtcmDecoder::new(reference);
            dec.push(&bytes);
            for flushed in [false, true] {
                if flushed {
                    dec.flush();
                }
                while let Some(item) = dec.next_item() {
                    if let DecodedItem::Message {
                        message: Message::Station(StationMessage::Arp(a)),
                        ..
                    } = item
                    {
                        return Ok(a.pos_ecef_m);
                    }
                }
            }
            Err(none())
        }
    }
}

/// The known position of the scenario's `[user] station`.
pub fn user_position_ecef_m(scn: &Scenario) -> Result<(String, [f64; 3]), EvalError> {
    let user = scn.user.as_ref().ok_or_else(|| EvalError::NoUser {
        file: scn.file.clone(),
    })?;
    Ok((
        user.station.clone(),
        station_position_ecef_m(scn, &user.station)?,
    ))
}

/// The `--out DIR` folder of a figure's details.
#[derive(Debug, Clone)]
pub struct OutDir {
    dir: PathBuf,
}

impl OutDir {
    /// Creates the folder named by `--out`, if given.
    pub fn from_args(a: &Args) -> Result<Option<OutDir>, EvalError> {
        match a.optional("out") {
            Some(d) => Ok(Some(OutDir::create(Path::new(d))?)),
            None => Ok(None),
        }
    }

    /// Creates `dir` (and its parents).
    pub fn create(dir: &Path) -> Result<OutDir, EvalError> {
        std::fs::create_dir_all(dir).map_err(|source| EvalError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
        Ok(OutDir {
            dir: dir.to_path_buf(),
        })
    }

    /// The folder.
    pub fn path(&self) -> &Path {
        &self.dir
    }

    /// Writes `contents` to `name` in the folder; returns its path.
    pub fn write(&self, name: &str, contents: &[u8]) -> Result<PathBuf, EvalError> {
        let path = self.dir.join(name);
        std::fs::write(&path, contents).map_err(|source| EvalError::Io {
            path: path.clone(),
            source,
        })?;
        Ok(path)
    }

    /// Writes `value` as pretty JSON to `name`.
    pub fn write_json(&self, name: &str, value: &serde_json::Value) -> Result<PathBuf, EvalError> {
        let mut text = serde_json::to_string_pretty(value).unwrap_or_else(|_| "null".into());
        text.push('\n');
        self.write(name, text.as_bytes())
    }
}

/// Prints the summary object as one line: the last line of stdout.
pub fn print_summary(summary: &serde_json::Value) {
    println!("{summary}");
}

/// Parses `--name` as a GPST calendar time `YYYY-MM-DDTHH:MM:SS[.fff]`.
pub fn time_option(
    a: &Args,
    option: &'static str,
) -> Result<Option<cnrtk_gnss::GpsTime>, EvalError> {
    match a.optional(option) {
        None => Ok(None),
        Some(v) => scenario::parse_gpst(v)
            .map(Some)
            .ok_or_else(|| EvalError::BadOption {
                option,
                value: v.to_string(),
                expected: "a GPST time YYYY-MM-DDTHH:MM:SS[.fff]",
            }),
    }
}
