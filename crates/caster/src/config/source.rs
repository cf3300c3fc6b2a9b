//! Where a station's RTCM 3 stream comes from: an upstream NTRIP caster
//! (NTRIP v1 `GET` with `ICY 200 OK`, or v2 over HTTP/1.1, as in RTCM 10410.1),
//! an NTRIP source uploading to us (`SOURCE` / `POST`), a raw TCP stream, or a
//! recorded file for demos. Also the parsers for `ntrip://` URLs and
//! `host:port` strings.

use std::path::PathBuf;

use super::secret::{PasswordHash, Secret};

/// Default NTRIP port (IANA "ntrip", RTCM 10410.1).
pub const NTRIP_DEFAULT_PORT: u16 = 2101;

/// A station's stream source.
#[derive(Debug, Clone, PartialEq)]
pub enum Source {
    /// We connect to an NTRIP caster as a client.
    Ntrip(NtripSource),
    /// The station pushes its stream to us as an NTRIP source.
    Upload(UploadSource),
    /// We connect to a TCP server that sends raw RTCM 3.
    Tcp(TcpSource),
    /// A recorded RTCM 3 file, replayed (demos, tests).
    File(FileSource),
}

impl Source {
    /// The source kind as written in the file (`ntrip`, `upload`, `tcp`, `file`).
    pub fn kind(&self) -> &'static str {
        match self {
            Source::Ntrip(_) => "ntrip",
            Source::Upload(_) => "upload",
            Source::Tcp(_) => "tcp",
            Source::File(_) => "file",
        }
    }
}

/// NTRIP protocol version used as a client.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NtripVersion {
    /// NTRIP 1.0: `GET /MOUNT HTTP/1.0`, answered `ICY 200 OK`.
    V1,
    /// NTRIP 2.0: HTTP/1.1 with `Ntrip-Version: Ntrip/2.0`.
    V2,
}

/// `ntrip = "ntrip://user@host:port/MOUNT"`.
#[derive(Debug, Clone, PartialEq)]
pub struct NtripSource {
    pub host: String,
    pub port: u16,
    pub mount: String,
    pub user: Option<String>,
    /// From `password_env`.
    pub password: Option<Secret>,
    pub version: NtripVersion,
    /// Send the station's `position_ecef_m` upstream as a GGA sentence
    /// right after the request and then every interval (`gga = true`,
    /// `gga_interval_s`), for upstream mounts that need the rover position.
    pub gga_interval: Option<std::time::Duration>,
}

/// `upload = "MOUNT"`: the station pushes to this mount of ours.
#[derive(Debug, Clone, PartialEq)]
pub struct UploadSource {
    pub mount: String,
    pub auth: UploadAuth,
}

/// How an uploading station proves who it is.
#[derive(Debug, Clone, PartialEq)]
pub enum UploadAuth {
    /// A plain password, from `password_env`.
    Password(Secret),
    /// An argon2id hash, from `password_hash`.
    Hash(PasswordHash),
}

impl UploadAuth {
    /// Whether `password` is the upload password.
    pub fn verify(&self, password: &[u8]) -> bool {
        match self {
            UploadAuth::Password(secret) => constant_time_eq(secret.expose().as_bytes(), password),
            UploadAuth::Hash(hash) => hash.verify(password),
        }
    }
}

fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// `tcp = "host:port"`.
#[derive(Debug, Clone, PartialEq)]
pub struct TcpSource {
    pub host: String,
    pub port: u16,
}

/// `file = "path"`, relative paths taken from the configuration file's folder.
#[derive(Debug, Clone, PartialEq)]
pub struct FileSource {
    pub path: PathBuf,
    /// Epochs replayed per second.
    pub rate_hz: f64,
    /// Start again at the end of the file.
    pub looped: bool,
}

/// The parts of an `ntrip://` URL.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NtripUrl {
    pub user: Option<String>,
    pub host: String,
    pub port: u16,
    pub mount: String,
}

/// Parses `ntrip://[user@]host[:port]/MOUNT` (port 2101 by default; an IPv6
/// host in brackets). A password in the URL is refused: it belongs in the
/// environment (`password_env`).
pub fn parse_ntrip_url(url: &str) -> Result<NtripUrl, &'static str> {
    let rest = url
        .strip_prefix("ntrip://")
        .ok_or("the scheme must be ntrip://")?;
    if rest.contains(['?', '#']) {
        return Err("a query or fragment is not allowed");
    }
    let (authority, mount) = rest.split_once('/').ok_or("the /MOUNT is missing")?;
    if mount.is_empty() {
        return Err("the /MOUNT is missing");
    }
    if mount.contains('/') || !is_name(mount) {
        return Err("the mount must be one name of A-Z a-z 0-9 _ - .");
    }
    let (user, hostport) = match authority.rsplit_once('@') {
        Some((userinfo, hostport)) => {
            if userinfo.contains(':') {
                return Err("a password in the URL is not allowed; use password_env");
            }
            if userinfo.is_empty() {
                return Err("the user before @ is empty");
            }
            (Some(userinfo.to_string()), hostport)
        }
        None => (None, authority),
    };
    let (host, port) = split_host_port(hostport, Some(NTRIP_DEFAULT_PORT))?;
    Ok(NtripUrl {
        user,
        host,
        port,
        mount: mount.to_string(),
    })
}

/// Parses `host:port` (an IPv6 host in brackets).
pub fn parse_host_port(value: &str) -> Result<(String, u16), &'static str> {
    split_host_port(value, None)
}

fn split_host_port(value: &str, default_port: Option<u16>) -> Result<(String, u16), &'static str> {
    let (host, port) = if let Some(rest) = value.strip_prefix('[') {
        let (host, after) = rest.split_once(']').ok_or("an unclosed [ in the host")?;
        if host.parse::<std::net::Ipv6Addr>().is_err() {
            return Err("the host in [ ] is not an IPv6 address");
        }
        match after {
            "" => (host, None),
            p => (host, Some(p.strip_prefix(':').ok_or("junk after ]")?)),
        }
    } else {
        match value.split_once(':') {
            Some((h, p)) => (h, Some(p)),
            None => (value, None),
        }
    };
    if host.is_empty() {
        return Err("the host is empty");
    }
    if !host
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | '_' | ':'))
    {
        return Err("the host has characters a host name cannot have");
    }
    let port = match (port, default_port) {
        (Some(p), _) => p
            .parse::<u16>()
            .ok()
            .filter(|&p| p != 0)
            .ok_or("the port is not a number from 1 to 65535")?,
        (None, Some(d)) => d,
        (None, None) => return Err("the :port is missing"),
    };
    Ok((host.to_string(), port))
}

/// Names of stations, networks, mounts and users: 1 to 64 characters of
/// `A-Z a-z 0-9 _ - .` (safe in an NTRIP request line and a sourcetable).
pub fn is_name(s: &str) -> bool {
    !s.is_empty()
        && s.len() <= 64
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ntrip_url_takes_default_port_and_optional_user() {
        let u = parse_ntrip_url("ntrip://caster.example.org/GARR0").expect("valid");
        assert_eq!(u.port, 2101);
        assert_eq!(u.user, None);
        assert_eq!(u.host, "caster.example.org");
        assert_eq!(u.mount, "GARR0");
        let u = parse_ntrip_url("ntrip://me@10.1.2.3:2102/M").expect("valid");
        assert_eq!(u.user.as_deref(), Some("me"));
        assert_eq!((u.host.as_str(), u.port), ("10.1.2.3", 2102));
        let u = parse_ntrip_url("ntrip://[::1]:2103/M").expect("valid");
        assert_eq!((u.host.as_str(), u.port), ("::1", 2103));
    }

    #[test]
    fn ntrip_url_rejects_password_scheme_port_and_mount_errors() {
        for bad in [
            "http://host/M",
            "ntrip://u:pw@host/M",
            "ntrip://host:0/M",
            "ntrip://host:70000/M",
            "ntrip://host",
            "ntrip://host/",
            "ntrip://host/a/b",
            "ntrip:///M",
            "ntrip://host/M?x=1",
            "ntrip://[zz]/M",
        ] {
            assert!(parse_ntrip_url(bad).is_err(), "{bad} accepted");
        }
    }

    #[test]
    fn host_port_needs_a_port() {
        assert_eq!(
            parse_host_port("st1.example:5000").expect("valid"),
            ("st1.example".to_string(), 5000)
        );
        assert!(parse_host_port("st1.example").is_err());
        assert!(parse_host_port(":5000").is_err());
        assert!(parse_host_port("h:x").is_err());
    }
}
