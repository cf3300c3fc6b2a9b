//! `cnrtk dump FILE|-`: one JSON object per RTCM 3 message of a file or of
//! stdin (DESIGN.md section 4). Observation messages (MSM4–7, 1001–1004,
//! 1009–1012) print their epoch in GPST and every observation with invalid
//! values left out; station messages print their fields; ephemerides their
//! satellite and toe; unknown or undecodable frames `{"type":n,"error":".."}`.
//!
//! Options: `--date YYYY-MM-DD[THH:MM:SS]` gives the day of the data (GPST) to
//! resolve week numbers — without it the wall clock is taken as a guess and
//! replaced by the first Galileo/BeiDou ephemeris (see
//! [`cnrtk_proto::message::TimeReference`]); `--epochs` prints assembled
//! epochs (`{"epoch":..}` objects) instead of messages; `--stats` prints a
//! final summary object on stderr.

use crate::args::Args;
use anyhow::{anyhow, Context, Result};
use cnrtk_gnss::ephemeris::Ephemeris;
use cnrtk_gnss::time::Calendar;
use cnrtk_gnss::{GpsTime, ObsEpoch, SatObs};
use cnrtk_proto::epoch::ObsMessage;
use cnrtk_proto::message::{DecodedItem, Message, RtcmDecoder, TimeReference};
use cnrtk_proto::station::StationMessage;
use serde_json::{json, Map, Value};
use std::io::{Read, Write};

/// Parses `YYYY-MM-DD` (taken at 12:00 GPST, so a day of data is within
/// half a day) or `YYYY-MM-DDTHH:MM:SS` (GPST).
pub fn parse_date(text: &str) -> Result<GpsTime> {
    let bad = || anyhow!("bad --date {text:?}: expected YYYY-MM-DD or YYYY-MM-DDTHH:MM:SS");
    let (date, time) = match text.split_once(['T', ' ']) {
        Some((d, t)) => (d, Some(t)),
        None => (text, None),
    };
    let d: Vec<&str> = date.split('-').collect();
    if d.len() != 3 {
        return Err(bad());
    }
    let year: i32 = d[0].parse().map_err(|_| bad())?;
    let month: u32 = d[1].parse().map_err(|_| bad())?;
    let day: u32 = d[2].parse().map_err(|_| bad())?;
    let (hour, minute, second) = match time {
        None => (12, 0, 0.0),
        Some(t) => {
            let p: Vec<&str> = t.split(':').collect();
            if p.len() != 3 {
                return Err(bad());
            }
            (
                p[0].parse().map_err(|_| bad())?,
                p[1].parse().map_err(|_| bad())?,
                p[2].parse().map_err(|_| bad())?,
            )
        }
    };
    if hour > 23 || minute > 59 {
        return Err(bad());
    }
    GpsTime::from_calendar(Calendar::new(year, month, day, hour, minute, second))
        .map_err(|e| anyhow!("bad --date {text:?}: {e}"))
}

/// The wall clock as GPST (a guess for the week of live data).
fn now_gpst() -> GpsTime {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64());
    // 1970-01-01 is 3657 days before the GPS epoch; GPST − UTC = 18 s since 2017.
    GpsTime::new(0, secs - 3657.0 * 86_400.0 + 18.0)
}

fn num(v: f64) -> Value {
    serde_json::Number::from_f64(v).map_or(Value::Null, Value::Number)
}

fn time_fields(m: &mut Map<String, Value>, t: GpsTime) {
    m.insert("gps_week".into(), json!(t.week()));
    m.insert("tow_s".into(), num((t.tow_s() * 1e6).round() / 1e6));
}

fn obs_list(sats: &[SatObs]) -> Vec<Value> {
    let mut out = Vec::new();
    for sat in sats {
        for s in &sat.signals {
            let mut o = Map::new();
            o.insert("sat".into(), json!(sat.sat.to_string()));
            o.insert("signal".into(), json!(s.code.to_string()));
            let fields = [
                ("pseudorange_m", s.pseudorange_m),
                ("phase_cycles", s.phase_cycles),
                ("doppler_hz", s.doppler_hz),
                ("cnr_dbhz", s.cnr_dbhz),
                ("lock_s", s.lock_s),
            ];
            for (k, v) in fields {
                if let Some(v) = v {
                    o.insert(k.into(), num(v));
                }
            }
            if s.half_cycle {
                o.insert("half_cycle".into(), json!(true));
            }
            if s.loss_of_lock {
                o.insert("loss_of_lock".into(), json!(true));
            }
            if let Some(ch) = sat.glo_channel {
                o.insert("glo_channel".into(), json!(ch));
            }
            out.push(Value::Object(o));
        }
    }
    out
}

/// The JSON object of one observation message.
pub fn obs_message_json(o: &ObsMessage) -> Value {
    let mut m = Map::new();
    m.insert("type".into(), json!(o.msg_type));
    m.insert("station".into(), json!(o.station_id));
    time_fields(&mut m, o.time);
    m.insert("more_follow".into(), json!(o.more_follow));
    m.insert("obs".into(), Value::Array(obs_list(&o.sats)));
    Value::Object(m)
}

/// The JSON object of one assembled epoch.
pub fn epoch_json(e: &ObsEpoch) -> Value {
    let mut m = Map::new();
    m.insert("epoch".into(), json!(true));
    m.insert("station".into(), json!(e.station_id));
    time_fields(&mut m, e.time);
    m.insert("obs".into(), Value::Array(obs_list(&e.sats)));
    Value::Object(m)
}

fn station_json(s: &StationMessage) -> Value {
    let mut v = match s {
        StationMessage::Arp(a) => json!({
            "station": a.station_id,
            "itrf_year": a.itrf_year,
            "gps": a.gps, "glonass": a.glonass, "galileo": a.galileo,
            "virtual": a.reference_station_virtual,
            "pos_ecef_m": a.pos_ecef_m.iter().map(|&x| num(x)).collect::<Vec<_>>(),
            "single_receiver_oscillator": a.single_receiver_oscillator,
            "quarter_cycle": a.quarter_cycle,
            "antenna_height_m": a.antenna_height_m.map(num),
        }),
        StationMessage::Antenna(a) => json!({
            "station": a.station_id,
            "antenna": a.descriptor,
            "setup_id": a.setup_id,
            "antenna_serial": a.serial,
        }),
        StationMessage::ReceiverAntenna(r) => json!({
            "station": r.station_id,
            "antenna": r.antenna,
            "setup_id": r.setup_id,
            "antenna_serial": r.antenna_serial,
            "receiver": r.receiver,
            "firmware": r.firmware,
            "receiver_serial": r.receiver_serial,
        }),
        StationMessage::GlonassBiases(g) => json!({
            "station": g.station_id,
            "aligned": g.aligned,
            "biases_m": g.biases_m.iter().map(|b| b.map(num)).collect::<Vec<_>>(),
        }),
    };
    if let Value::Object(m) = &mut v {
        m.retain(|_, x| !x.is_null());
        m.insert("type".into(), json!(s.msg_type()));
    }
    v
}

fn ephemeris_json(msg_type: u16, e: &Ephemeris) -> Value {
    let mut m = Map::new();
    m.insert("type".into(), json!(msg_type));
    m.insert("sat".into(), json!(e.sat().to_string()));
    let toe = e.toe();
    m.insert("toe_week".into(), json!(toe.week()));
    m.insert("toe_tow_s".into(), num(toe.tow_s()));
    m.insert("iode".into(), json!(e.iode()));
    if let Ephemeris::Glonass(g) = e {
        m.insert("glo_channel".into(), json!(g.channel));
    }
    Value::Object(m)
}

/// The JSON object of one decoder item, or `None` for epochs when messages
/// are printed (and for messages when epochs are printed).
pub fn item_json(item: &DecodedItem, epochs: bool) -> Option<Value> {
    match item {
        DecodedItem::Epoch(e) => epochs.then(|| epoch_json(e)),
        _ if epochs => None,
        DecodedItem::Error { msg_type, error } => {
            Some(json!({"type": msg_type, "error": error.to_string()}))
        }
        DecodedItem::Message { message, obs } => Some(match (message, obs) {
            (_, Some(o)) => obs_message_json(o),
            (Message::Station(s), _) => station_json(s),
            (Message::Ephemeris(e), _) => ephemeris_json(message.msg_type(), e),
            (m, _) => json!({
                "type": m.msg_type(),
                "error": format!("message type {} is not decoded", m.msg_type()),
            }),
        }),
    }
}

/// The options this command takes (each `--NAME VALUE`); `cnrtk help`
/// names every one (tested).
pub const OPTIONS: &[&str] = &["date"];
/// Its switches (`--NAME`, no value).
pub const SWITCHES: &[&str] = &["epochs", "stats"];

/// Runs the command.
pub fn run(args: &[String]) -> Result<()> {
    let a = Args::parse(args, OPTIONS, SWITCHES)?;
    let [input] = a.positional() else {
        anyhow::bail!("usage: cnrtk dump [--date YYYY-MM-DD] [--epochs] [--stats] FILE|-");
    };
    let reference = match a.optional("date") {
        Some(d) => TimeReference::Known(parse_date(d)?),
        None => TimeReference::Guess(now_gpst()),
    };
    let mut reader: Box<dyn Read> = if input == "-" {
        Box::new(std::io::stdin().lock())
    } else {
        Box::new(std::fs::File::open(input).with_context(|| format!("opening {input}"))?)
    };
    let epochs = a.switch("epochs");
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let mut decoder = RtcmDecoder::new(reference);
    let mut buf = vec![0u8; 65_536];
    let emit = |decoder: &mut RtcmDecoder, out: &mut dyn Write| -> Result<()> {
        while let Some(item) = decoder.next_item() {
            if let Some(v) = item_json(&item, epochs) {
                writeln!(out, "{v}")?;
            }
        }
        Ok(())
    };
    loop {
        let n = match reader.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(e).with_context(|| format!("reading {input}")),
        };
        decoder.push(&buf[..n]);
        if let Err(e) = emit(&mut decoder, &mut out) {
            if is_broken_pipe(&e) {
                return Ok(());
            }
            return Err(e);
        }
    }
    decoder.flush();
    let done = emit(&mut decoder, &mut out).and_then(|()| Ok(out.flush()?));
    if let Err(e) = done {
        if !is_broken_pipe(&e) {
            return Err(e);
        }
    }
    if a.switch("stats") {
        let s = decoder.stats();
        eprintln!(
            "{}",
            json!({
                "frames": s.scan.frames,
                "bytes_skipped": s.scan.bytes_skipped,
                "crc_failures": s.scan.crc_failures,
                "messages": s.messages,
                "errors": s.errors,
                "unknown": s.unknown,
                "epochs": s.epochs,
                "skipped_cells": s.skipped_cells,
            })
        );
    }
    Ok(())
}

fn is_broken_pipe(e: &anyhow::Error) -> bool {
    e.downcast_ref::<std::io::Error>()
        .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
}
