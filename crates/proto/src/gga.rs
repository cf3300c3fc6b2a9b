//! NMEA 0183 GGA sentences (Global Positioning System Fix Data, NMEA 0183
//! v4.10 §"GGA"): what a rover sends its caster to say where it is (NTRIP
//! 1.0 after the request head, NTRIP 2.0 also in the `Ntrip-GGA` header,
//! RTCM 10410.1 §2.1.2).
//!
//! `$ttGGA,hhmmss.ss,ddmm.mmmm,N|S,dddmm.mmmm,E|W,q,nn,hdop,alt,M,sep,M,age,station*hh`
//!
//! Parsing accepts the talkers GP/GN/GL/GA/GB/BD/GQ, surrounding whitespace
//! and CR/LF, empty fields (no fix yet), a missing checksum — but not a wrong
//! one. Coordinates are range-checked (degrees ≤ 90/180, minutes < 60).
//! Writing produces what RTKLIB's str2str sends upstream: seven decimals of
//! arc-minutes (≈ 0.2 mm), a correct checksum and CRLF.

use cnrtk_gnss::coord::Geodetic;
use cnrtk_gnss::time::GpsTime;
use std::fmt::Write as _;
use thiserror::Error;

/// Longest sentence accepted (NMEA says 82 characters, real receivers and
/// RTKLIB write more decimals; this only bounds hostile input).
pub const MAX_SENTENCE_LEN: usize = 256;

/// The most fields after the address a GGA sentence has.
const MAX_FIELDS: usize = 14;

/// Why a GGA sentence was rejected.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum GgaError {
    #[error("sentence is empty")]
    Empty,
    #[error("sentence of {len} bytes exceeds {max}")]
    TooLong { len: usize, max: usize },
    #[error("sentence does not start with '$'")]
    NoDollar,
    #[error("sentence contains a non-printable or non-ASCII byte 0x{byte:02x}")]
    BadByte { byte: u8 },
    #[error("not a GGA sentence: address {address:?}")]
    NotGga { address: String },
    #[error("unknown talker {talker:?}")]
    UnknownTalker { talker: String },
    #[error("checksum field {field:?} is not two hex digits")]
    BadChecksumField { field: String },
    #[error("checksum mismatch: sentence says {stated:02X}, computed {computed:02X}")]
    BadChecksum { stated: u8, computed: u8 },
    #[error("GGA has {count} fields, expected 12 to 14")]
    FieldCount { count: usize },
    #[error("field {field}: cannot parse {value:?}")]
    BadField { field: &'static str, value: String },
    #[error("field {field}: {value:?} is out of range")]
    OutOfRange { field: &'static str, value: String },
    #[error("latitude and longitude must both be present or both be empty")]
    PartialPosition,
}

/// NMEA talker identifier of the sentence.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Talker {
    /// `GP`, GPS.
    Gp,
    /// `GN`, combined GNSS.
    Gn,
    /// `GL`, GLONASS.
    Gl,
    /// `GA`, Galileo.
    Ga,
    /// `GB`, BeiDou (NMEA 4.11).
    Gb,
    /// `BD`, BeiDou (older receivers).
    Bd,
    /// `GQ`, QZSS.
    Gq,
}

impl Talker {
    pub fn from_code(code: &str) -> Option<Talker> {
        Some(match code {
            "GP" => Talker::Gp,
            "GN" => Talker::Gn,
            "GL" => Talker::Gl,
            "GA" => Talker::Ga,
            "GB" => Talker::Gb,
            "BD" => Talker::Bd,
            "GQ" => Talker::Gq,
            _ => return None,
        })
    }

    pub fn code(self) -> &'static str {
        match self {
            Talker::Gp => "GP",
            Talker::Gn => "GN",
            Talker::Gl => "GL",
            Talker::Ga => "GA",
            Talker::Gb => "GB",
            Talker::Bd => "BD",
            Talker::Gq => "GQ",
        }
    }
}

/// One GGA sentence. Every field that may be empty on the wire is an
/// `Option`.
#[derive(Debug, Clone, PartialEq)]
pub struct Gga {
    pub talker: Talker,
    /// UTC time of day of the fix, seconds since 00:00 (0 ≤ t < 86401).
    pub utc_time_of_day_s: Option<f64>,
    /// Latitude, degrees, north positive.
    pub lat_deg: Option<f64>,
    /// Longitude, degrees, east positive.
    pub lon_deg: Option<f64>,
    /// Fix quality 0–9 (0 invalid, 1 GPS, 2 DGPS, 4 RTK fixed, 5 RTK float, ...).
    pub quality: Option<u8>,
    pub satellites: Option<u8>,
    pub hdop: Option<f64>,
    /// Antenna altitude above mean sea level (geoid), metres.
    pub altitude_msl_m: Option<f64>,
    /// Geoid separation: ellipsoid height minus MSL altitude, metres.
    pub geoid_separation_m: Option<f64>,
    /// Age of the differential corrections, seconds.
    pub dgps_age_s: Option<f64>,
    pub dgps_station: Option<u16>,
}

/// XOR of the bytes between `$` and `*`.
pub fn checksum(body: &[u8]) -> u8 {
    body.iter().fold(0, |acc, b| acc ^ b)
}

impl Gga {
    /// A sentence for a fixed position at a UTC time of day: altitude is the
    /// ellipsoidal height and the geoid separation 0, so that
    /// [`Gga::ellipsoidal_height_m`] returns `pos.height_m` exactly. Quality
    /// 1 (GPS fix), 10 satellites, HDOP 1.0.
    pub fn from_position(pos: Geodetic, utc_time_of_day_s: f64) -> Gga {
        Gga {
            talker: Talker::Gp,
            utc_time_of_day_s: Some(utc_time_of_day_s.rem_euclid(86_400.0)),
            lat_deg: Some(pos.lat_rad.to_degrees()),
            lon_deg: Some(pos.lon_rad.to_degrees()),
            quality: Some(1),
            satellites: Some(10),
            hdop: Some(1.0),
            altitude_msl_m: Some(pos.height_m),
            geoid_separation_m: Some(0.0),
            dgps_age_s: None,
            dgps_station: None,
        }
    }

    /// [`Gga::from_position`] at a GPS time (converted to UTC).
    pub fn from_position_at(pos: Geodetic, t: GpsTime) -> Gga {
        let c = t.to_utc();
        let tod_s = f64::from(c.hour) * 3600.0 + f64::from(c.minute) * 60.0 + c.second;
        Gga::from_position(pos, tod_s)
    }

    /// Ellipsoidal height: MSL altitude plus geoid separation (both needed).
    pub fn ellipsoidal_height_m(&self) -> Option<f64> {
        Some(self.altitude_msl_m? + self.geoid_separation_m?)
    }

    /// The position as geodetic coordinates, if the sentence has latitude,
    /// longitude, altitude and geoid separation.
    pub fn position(&self) -> Option<Geodetic> {
        Some(Geodetic::from_degrees(
            self.lat_deg?,
            self.lon_deg?,
            self.ellipsoidal_height_m()?,
        ))
    }

    /// True when the quality field says there is a fix (1–9).
    pub fn has_fix(&self) -> bool {
        matches!(self.quality, Some(1..=9))
    }

    /// Parses one sentence. Leading/trailing whitespace (and CR/LF) is
    /// ignored; the `*hh` checksum is optional but checked when present.
    pub fn parse(sentence: &[u8]) -> Result<Gga, GgaError> {
        let s = trim_ascii(sentence);
        if s.is_empty() {
            return Err(GgaError::Empty);
        }
        if s.len() > MAX_SENTENCE_LEN {
            return Err(GgaError::TooLong {
                len: s.len(),
                max: MAX_SENTENCE_LEN,
            });
        }
        if let Some(&byte) = s.iter().find(|b| !(0x20..0x7f).contains(*b)) {
            return Err(GgaError::BadByte { byte });
        }
        let s = std::str::from_utf8(s).map_err(|_| GgaError::BadByte { byte: 0x80 })?;
        let rest = s.strip_prefix('$').ok_or(GgaError::NoDollar)?;
        let body = match rest.split_once('*') {
            Some((body, cs)) => {
                let stated = parse_checksum(cs)?;
                let computed = checksum(body.as_bytes());
                if stated != computed {
                    return Err(GgaError::BadChecksum { stated, computed });
                }
                body
            }
            None => rest,
        };
        // The address and the fields, without an allocation: those past
        // the most a GGA has are only counted (and refused below).
        let mut fields = [""; MAX_FIELDS + 1];
        let mut n = 0;
        for part in body.split(',') {
            if let Some(slot) = fields.get_mut(n) {
                *slot = part;
            }
            n += 1;
        }
        let address = fields[0];
        if address.len() != 5 || !address.ends_with("GGA") {
            return Err(GgaError::NotGga {
                address: address.chars().take(16).collect(),
            });
        }
        let talker = Talker::from_code(&address[..2]).ok_or_else(|| GgaError::UnknownTalker {
            talker: address[..2].to_string(),
        })?;
        let count = n - 1;
        if !(12..=MAX_FIELDS).contains(&count) {
            return Err(GgaError::FieldCount { count });
        }
        let f = |i: usize| fields.get(i).copied().unwrap_or("");

        let utc_time_of_day_s = parse_time(f(1))?;
        let lat_deg = parse_coordinate(f(2), f(3), "latitude", 2, 90.0, ('N', 'S'))?;
        let lon_deg = parse_coordinate(f(4), f(5), "longitude", 3, 180.0, ('E', 'W'))?;
        if lat_deg.is_some() != lon_deg.is_some() {
            return Err(GgaError::PartialPosition);
        }
        let quality = parse_opt::<u8>(f(6), "quality")?;
        if let Some(q) = quality {
            if q > 9 || f(6).len() != 1 {
                return Err(out_of_range("quality", f(6)));
            }
        }
        let satellites = parse_opt::<u8>(f(7), "satellites")?;
        if satellites.is_some_and(|n| n > 99) {
            return Err(out_of_range("satellites", f(7)));
        }
        let hdop = parse_opt_f64(f(8), "hdop")?;
        if hdop.is_some_and(|h| h < 0.0) {
            return Err(out_of_range("hdop", f(8)));
        }
        let altitude_msl_m = parse_opt_f64(f(9), "altitude")?;
        check_unit(f(10), "altitude unit")?;
        let geoid_separation_m = parse_opt_f64(f(11), "geoid separation")?;
        check_unit(f(12), "geoid separation unit")?;
        if altitude_msl_m.is_some_and(|a| a.abs() > 1.0e6) {
            return Err(out_of_range("altitude", f(9)));
        }
        if geoid_separation_m.is_some_and(|g| g.abs() > 1.0e4) {
            return Err(out_of_range("geoid separation", f(11)));
        }
        let dgps_age_s = parse_opt_f64(f(13), "dgps age")?;
        if dgps_age_s.is_some_and(|a| a < 0.0) {
            return Err(out_of_range("dgps age", f(13)));
        }
        let dgps_station = parse_opt::<u16>(f(14), "dgps station")?;
        Ok(Gga {
            talker,
            utc_time_of_day_s,
            lat_deg,
            lon_deg,
            quality,
            satellites,
            hdop,
            altitude_msl_m,
            geoid_separation_m,
            dgps_age_s,
            dgps_station,
        })
    }

    /// The sentence with checksum and CRLF, e.g.
    /// `$GPGGA,123519.00,4807.0380000,N,01131.0000000,E,1,10,1.0,545.400,M,46.900,M,,*hh\r\n`.
    pub fn to_sentence(&self) -> String {
        let mut body = String::with_capacity(96);
        body.push_str(self.talker.code());
        body.push_str("GGA,");
        if let Some(t) = self.utc_time_of_day_s {
            let cs = (t * 100.0).round() as u64 % 8_640_000;
            let _ = write!(
                body,
                "{:02}{:02}{:02}.{:02}",
                cs / 360_000,
                cs / 6000 % 60,
                cs / 100 % 60,
                cs % 100
            );
        }
        body.push(',');
        write_coordinate(&mut body, self.lat_deg, 2, ('N', 'S'));
        body.push(',');
        write_coordinate(&mut body, self.lon_deg, 3, ('E', 'W'));
        body.push(',');
        if let Some(q) = self.quality {
            let _ = write!(body, "{}", q.min(9));
        }
        body.push(',');
        if let Some(n) = self.satellites {
            let _ = write!(body, "{:02}", n.min(99));
        }
        body.push(',');
        if let Some(h) = self.hdop {
            let _ = write!(body, "{h:.1}");
        }
        body.push(',');
        if let Some(a) = self.altitude_msl_m {
            let _ = write!(body, "{a:.3}");
        }
        body.push_str(",M,");
        if let Some(g) = self.geoid_separation_m {
            let _ = write!(body, "{g:.3}");
        }
        body.push_str(",M,");
        if let Some(a) = self.dgps_age_s {
            let _ = write!(body, "{a:.1}");
        }
        body.push(',');
        if let Some(s) = self.dgps_station {
            let _ = write!(body, "{s:04}");
        }
        let cs = checksum(body.as_bytes());
        format!("${body}*{cs:02X}\r\n")
    }
}

fn trim_ascii(mut s: &[u8]) -> &[u8] {
    while let [first, rest @ ..] = s {
        if first.is_ascii_whitespace() {
            s = rest;
        } else {
            break;
        }
    }
    while let [rest @ .., last] = s {
        if last.is_ascii_whitespace() {
            s = rest;
        } else {
            break;
        }
    }
    s
}

fn out_of_range(field: &'static str, value: &str) -> GgaError {
    GgaError::OutOfRange {
        field,
        value: value.to_string(),
    }
}

fn bad_field(field: &'static str, value: &str) -> GgaError {
    GgaError::BadField {
        field,
        value: value.to_string(),
    }
}

fn parse_checksum(cs: &str) -> Result<u8, GgaError> {
    let bad = || GgaError::BadChecksumField {
        field: cs.to_string(),
    };
    if cs.len() != 2 || !cs.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(bad());
    }
    u8::from_str_radix(cs, 16).map_err(|_| bad())
}

/// A plain decimal number: optional sign, digits, at most one point.
fn is_decimal(s: &str) -> bool {
    let digits = s.strip_prefix('-').unwrap_or(s);
    let mut points = 0;
    let mut any_digit = false;
    for b in digits.bytes() {
        match b {
            b'0'..=b'9' => any_digit = true,
            b'.' => points += 1,
            _ => return false,
        }
    }
    any_digit && points <= 1
}

fn parse_opt_f64(s: &str, field: &'static str) -> Result<Option<f64>, GgaError> {
    if s.is_empty() {
        return Ok(None);
    }
    if !is_decimal(s) {
        return Err(bad_field(field, s));
    }
    s.parse::<f64>().map(Some).map_err(|_| bad_field(field, s))
}

fn parse_opt<T: std::str::FromStr>(s: &str, field: &'static str) -> Result<Option<T>, GgaError> {
    if s.is_empty() {
        return Ok(None);
    }
    if !s.bytes().all(|b| b.is_ascii_digit()) {
        return Err(bad_field(field, s));
    }
    s.parse::<T>().map(Some).map_err(|_| out_of_range(field, s))
}

fn check_unit(s: &str, field: &'static str) -> Result<(), GgaError> {
    if s.is_empty() || s == "M" {
        Ok(())
    } else {
        Err(bad_field(field, s))
    }
}

fn parse_time(s: &str) -> Result<Option<f64>, GgaError> {
    if s.is_empty() {
        return Ok(None);
    }
    let (int, frac) = s.split_once('.').unwrap_or((s, ""));
    if int.len() != 6
        || !int.bytes().all(|b| b.is_ascii_digit())
        || !frac.bytes().all(|b| b.is_ascii_digit())
        || frac.len() > 9
    {
        return Err(bad_field("time", s));
    }
    let num = |r: std::ops::Range<usize>| int[r].parse::<u32>().unwrap_or(99);
    let (h, m) = (num(0..2), num(2..4));
    // "ss", "ss." or "ss.fff": each a valid decimal (digits checked above).
    let sec: f64 = s[4..].parse().map_err(|_| bad_field("time", s))?;
    if h > 23 || m > 59 || sec >= 61.0 {
        return Err(out_of_range("time", s));
    }
    Ok(Some(f64::from(h) * 3600.0 + f64::from(m) * 60.0 + sec))
}

/// `ddmm.mmmm` / `dddmm.mmmm` plus hemisphere.
fn parse_coordinate(
    value: &str,
    hemisphere: &str,
    field: &'static str,
    deg_digits: usize,
    max_deg: f64,
    (pos, neg): (char, char),
) -> Result<Option<f64>, GgaError> {
    if value.is_empty() && hemisphere.is_empty() {
        return Ok(None);
    }
    if value.is_empty() || hemisphere.is_empty() {
        return Err(GgaError::PartialPosition);
    }
    let (int, frac) = value.split_once('.').unwrap_or((value, ""));
    if int.len() < 3
        || int.len() > deg_digits + 2
        || !int.bytes().all(|b| b.is_ascii_digit())
        || !frac.bytes().all(|b| b.is_ascii_digit())
    {
        return Err(bad_field(field, value));
    }
    let split = int.len() - 2;
    let deg: f64 = int[..split].parse().map_err(|_| bad_field(field, value))?;
    // "mm", "mm." or "mm.mmm": each a valid decimal (digits checked above).
    let min: f64 = value[split..]
        .parse()
        .map_err(|_| bad_field(field, value))?;
    if deg > max_deg || min >= 60.0 {
        return Err(out_of_range(field, value));
    }
    let abs = deg + min / 60.0;
    if abs > max_deg {
        return Err(out_of_range(field, value));
    }
    let sign = match hemisphere.chars().next() {
        Some(c) if hemisphere.len() == 1 && c == pos => 1.0,
        Some(c) if hemisphere.len() == 1 && c == neg => -1.0,
        _ => return Err(bad_field(field, hemisphere)),
    };
    Ok(Some(sign * abs))
}

fn write_coordinate(
    out: &mut String,
    deg: Option<f64>,
    deg_digits: usize,
    (pos, neg): (char, char),
) {
    let Some(deg) = deg else {
        out.push(',');
        return;
    };
    const SCALE: f64 = 1.0e7;
    let total = (deg.abs() * 60.0 * SCALE).round() as u64;
    let whole_deg = total / (60 * SCALE as u64);
    let min_e7 = total % (60 * SCALE as u64);
    let _ = write!(
        out,
        "{:0width$}{:02}.{:07},{}",
        whole_deg,
        min_e7 / SCALE as u64,
        min_e7 % SCALE as u64,
        if deg < 0.0 { neg } else { pos },
        width = deg_digits
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_textbook_sentence() {
        let g =
            Gga::parse(b"$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47\r\n")
                .expect("valid");
        assert_eq!(g.talker, Talker::Gp);
        assert_eq!(
            g.utc_time_of_day_s,
            Some(12.0 * 3600.0 + 35.0 * 60.0 + 19.0)
        );
        assert!((g.lat_deg.expect("lat") - (48.0 + 7.038 / 60.0)).abs() < 1e-12);
        assert!((g.lon_deg.expect("lon") - (11.0 + 31.0 / 60.0)).abs() < 1e-12);
        assert_eq!(g.quality, Some(1));
        assert_eq!(g.satellites, Some(8));
        assert!((g.ellipsoidal_height_m().expect("h") - 592.3).abs() < 1e-9);
        assert_eq!(g.dgps_age_s, None);
    }

    #[test]
    fn write_then_parse_keeps_position_to_a_millimetre() {
        let pos = Geodetic::from_degrees(-35.3155, -149.0101, 603.25);
        let g = Gga::from_position(pos, 86_399.999);
        let s = g.to_sentence();
        let back = Gga::parse(s.as_bytes()).expect("own sentence parses");
        assert!((back.lat_deg.expect("lat") + 35.3155).abs() < 1e-8);
        assert!((back.lon_deg.expect("lon") + 149.0101).abs() < 1e-8);
        assert!((back.ellipsoidal_height_m().expect("h") - 603.25).abs() < 1e-3);
        assert!(s.starts_with("$GPGGA,000000.00,3518.9300000,S,14900.6060000,W,1,"));
    }

    /// Seconds and minutes with no decimals, a bare point, or up to nine
    /// decimals all read as the decimal number written.
    #[test]
    fn reads_every_decimal_form_of_time_and_coordinates() {
        let parse = |time: &str, lat: &str, lon: &str| {
            let body = format!("GPGGA,{time},{lat},N,{lon},W,1,08,0.9,545.4,M,46.9,M,,");
            Gga::parse(format!("${body}*{:02X}", checksum(body.as_bytes())).as_bytes())
        };
        for (time, sec) in [
            ("123519", 19.0),
            ("123519.", 19.0),
            ("123519.5", 19.5),
            ("123519.25", 19.25),
            ("123519.123456789", 19.123_456_789),
        ] {
            let g = parse(time, "4807.038", "01131.000").expect(time);
            assert_eq!(
                g.utc_time_of_day_s,
                Some(12.0 * 3600.0 + 35.0 * 60.0 + sec),
                "{time}"
            );
        }
        for (lat, min) in [
            ("4807", 7.0),
            ("4807.", 7.0),
            ("4807.5", 7.5),
            ("4807.0381234", 7.038_123_4),
        ] {
            let g = parse("123519", lat, "01131.25").expect(lat);
            assert_eq!(g.lat_deg, Some(48.0 + min / 60.0), "{lat}");
            assert_eq!(g.lon_deg, Some(-(11.0 + 31.25 / 60.0)));
        }
        assert_eq!(
            Gga::parse(b"$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,,,,,,,"),
            Err(GgaError::FieldCount { count: 20 })
        );
    }
}
