//! NTRIP handshakes, both ends, sans-I/O: NTRIP 1.0 (the de-facto protocol:
//! `GET /MOUNT HTTP/1.0`, `SOURCE password /MOUNT`, `ICY 200 OK`,
//! `SOURCETABLE 200 OK`) and NTRIP 2.0 (RTCM 10410.1 §2: HTTP/1.1 with
//! `Ntrip-Version: Ntrip/2.0`, `POST` uploads, Basic authentication,
//! `Ntrip-GGA`, `Ntrip-STR`, chunked transfer coding).
//!
//! Caster side: [`parse_request`] reads a request head and returns a typed
//! [`NtripRequest`] plus the number of head bytes consumed (what follows —
//! GGA lines, RTCM data — belongs to the caller); [`write_reply`] writes
//! every answer a caster gives. Client side: [`write_get`] and
//! [`write_source`] write requests, [`parse_response`] /
//! [`parse_source_response`] read the caster's answer. A partial head is
//! [`Parsed::Incomplete`]; oversized or malformed input is an [`NtripError`].
//! Heads are bounded ([`MAX_START_LINE`], [`MAX_HEADERS`], [`MAX_HEAD_BYTES`]),
//! header names are case-insensitive and bare `LF` line ends are accepted.

use base64::engine::general_purpose::STANDARD;
use base64::Engine as _;
use std::fmt;
use thiserror::Error;

/// Longest request or status line accepted.
pub const MAX_START_LINE: usize = 1024;
/// Most header fields accepted in one head.
pub const MAX_HEADERS: usize = 32;
/// Longest head accepted (start line, headers, blank line).
pub const MAX_HEAD_BYTES: usize = 8192;
/// Longest mountpoint name accepted.
pub const MAX_MOUNT_LEN: usize = 100;
/// Our `User-Agent` / `Source-Agent` / `Server` value.
pub const AGENT: &str = concat!("NTRIP cnrtk/", env!("CARGO_PKG_VERSION"));

/// Errors of the NTRIP handshake, either end.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum NtripError {
    #[error("start line longer than {max} bytes")]
    StartLineTooLong { max: usize },
    #[error("head longer than {max} bytes")]
    HeadTooLong { max: usize },
    #[error("more than {max} header fields")]
    TooManyHeaders { max: usize },
    #[error("malformed request line {line:?}")]
    BadRequestLine { line: String },
    #[error("unsupported method {method:?}")]
    UnsupportedMethod { method: String },
    #[error("unsupported HTTP version {version:?}")]
    BadHttpVersion { version: String },
    #[error("malformed header line {line:?}")]
    BadHeader { line: String },
    #[error("invalid mountpoint {mount:?}")]
    BadMount { mount: String },
    #[error("invalid Basic authorization: {reason}")]
    BadAuthorization { reason: &'static str },
    #[error("unsupported Ntrip-Version {value:?}")]
    UnsupportedNtripVersion { value: String },
    #[error("invalid Content-Length {value:?}")]
    BadContentLength { value: String },
    #[error("malformed status line {line:?}")]
    BadStatusLine { line: String },
    #[error("caster refused the credentials (401, realm {realm:?})")]
    Unauthorized { realm: Option<String> },
    #[error("caster does not know the mountpoint (404)")]
    MountNotFound,
    #[error("caster answered {status} {reason}")]
    HttpStatus { status: u16, reason: String },
    #[error("caster rejected the source: {message:?}")]
    SourceRejected { message: String },
    #[error("value of {field} contains CR, LF or another control character")]
    InvalidValue { field: &'static str },
}

/// Result of a sans-I/O parse: a value and the bytes it used, or "need more".
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Parsed<T> {
    Complete { value: T, consumed: usize },
    Incomplete,
}

/// NTRIP protocol version of a request or response.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NtripVersion {
    V1,
    V2,
}

/// User name and password (Basic authentication; for a v1 `SOURCE` the user
/// is empty). `Debug` never prints the password.
#[derive(Clone, PartialEq, Eq)]
pub struct Credentials {
    pub user: String,
    pub password: String,
}

impl Credentials {
    pub fn new(user: &str, password: &str) -> Credentials {
        Credentials {
            user: user.to_string(),
            password: password.to_string(),
        }
    }

    /// The `Authorization` header value: `Basic base64(user:password)`.
    pub fn basic_header_value(&self) -> String {
        format!(
            "Basic {}",
            STANDARD.encode(format!("{}:{}", self.user, self.password))
        )
    }
}

impl fmt::Debug for Credentials {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Credentials")
            .field("user", &self.user)
            .field("password", &"***")
            .finish()
    }
}

/// One header field as received (name in its original case).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Header {
    pub name: String,
    pub value: String,
}

/// What a client asks for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RequestKind {
    /// `GET /` — the sourcetable.
    Sourcetable,
    /// `GET /MOUNT` — a rover wants the stream.
    Stream { mount: String },
    /// `SOURCE password /MOUNT` (v1) or `POST /MOUNT` (v2) — a station uploads.
    Source { mount: String },
}

/// A parsed request head.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NtripRequest {
    pub kind: RequestKind,
    pub version: NtripVersion,
    /// From `Authorization: Basic`, or the password of a v1 `SOURCE` line.
    pub credentials: Option<Credentials>,
    /// `User-Agent`, or `Source-Agent` of a v1 source.
    pub user_agent: Option<String>,
    pub host: Option<String>,
    /// The `Ntrip-GGA` header (v2 rovers may send their position in the head).
    pub gga: Option<String>,
    /// `Ntrip-STR` (v2 source) or `STR:` (v1 source), if not empty.
    pub ntrip_str: Option<String>,
    /// `Transfer-Encoding: chunked` (v2 uploads).
    pub chunked: bool,
    pub content_length: Option<u64>,
    /// Every header field, in order.
    pub headers: Vec<Header>,
}

impl NtripRequest {
    /// The mountpoint, unless this is a sourcetable request.
    pub fn mount(&self) -> Option<&str> {
        match &self.kind {
            RequestKind::Sourcetable => None,
            RequestKind::Stream { mount } | RequestKind::Source { mount } => Some(mount),
        }
    }

    /// The first header with this name (case-insensitive).
    pub fn header(&self, name: &str) -> Option<&str> {
        find_header(&self.headers, name)
    }
}

fn find_header<'h>(headers: &'h [Header], name: &str) -> Option<&'h str> {
    headers
        .iter()
        .find(|h| h.name.eq_ignore_ascii_case(name))
        .map(|h| h.value.as_str())
}

fn excerpt(bytes: &[u8]) -> String {
    String::from_utf8_lossy(&bytes[..bytes.len().min(80)]).into_owned()
}

/// A line of the head: its bytes without the line end, and where the next
/// line starts.
struct Line<'a> {
    text: &'a [u8],
    next: usize,
}

/// The line starting at `start`, or `None` if its end is not in `buf` yet.
fn line_at(buf: &[u8], start: usize) -> Option<Line<'_>> {
    let rel = buf[start..].iter().position(|&b| b == b'\n')?;
    let mut text = &buf[start..start + rel];
    if let [rest @ .., b'\r'] = text {
        text = rest;
    }
    Some(Line {
        text,
        next: start + rel + 1,
    })
}

fn is_tchar(b: u8) -> bool {
    b.is_ascii_alphanumeric() || b"!#$%&'*+-.^_`|~".contains(&b)
}

fn parse_header_line(text: &[u8]) -> Result<Header, NtripError> {
    let bad = || NtripError::BadHeader {
        line: excerpt(text),
    };
    let colon = text.iter().position(|&b| b == b':').ok_or_else(bad)?;
    let (name, value) = (&text[..colon], &text[colon + 1..]);
    if name.is_empty() || !name.iter().all(|&b| is_tchar(b)) {
        return Err(bad());
    }
    if value.iter().any(|&b| (b < 0x20 && b != b'\t') || b == 0x7f) {
        return Err(bad());
    }
    let value = std::str::from_utf8(value).map_err(|_| bad())?;
    Ok(Header {
        name: String::from_utf8_lossy(name).into_owned(),
        value: value.trim_matches([' ', '\t']).to_string(),
    })
}

/// A whole head: start line, header fields, consumed bytes. With
/// `eof_ends_head`, the end of `buf` counts as the end of the head.
struct Head<'a> {
    start: &'a [u8],
    headers: Vec<Header>,
    consumed: usize,
}

fn split_head(buf: &[u8], eof_ends_head: bool) -> Result<Option<Head<'_>>, NtripError> {
    let limit = buf.len().min(MAX_HEAD_BYTES);
    let Some(first) = line_at(&buf[..limit], 0) else {
        if buf.len() > MAX_START_LINE {
            return Err(NtripError::StartLineTooLong {
                max: MAX_START_LINE,
            });
        }
        if eof_ends_head && !buf.is_empty() {
            return Ok(Some(Head {
                start: buf,
                headers: Vec::new(),
                consumed: buf.len(),
            }));
        }
        return Ok(None);
    };
    if first.text.len() > MAX_START_LINE {
        return Err(NtripError::StartLineTooLong {
            max: MAX_START_LINE,
        });
    }
    let mut headers = Vec::new();
    let mut pos = first.next;
    loop {
        match line_at(&buf[..limit], pos) {
            Some(line) if line.text.is_empty() => {
                return Ok(Some(Head {
                    start: first.text,
                    headers,
                    consumed: line.next,
                }));
            }
            Some(line) => {
                if headers.len() == MAX_HEADERS {
                    return Err(NtripError::TooManyHeaders { max: MAX_HEADERS });
                }
                headers.push(parse_header_line(line.text)?);
                pos = line.next;
            }
            None => {
                if buf.len() >= MAX_HEAD_BYTES {
                    return Err(NtripError::HeadTooLong {
                        max: MAX_HEAD_BYTES,
                    });
                }
                if eof_ends_head {
                    if pos < buf.len() {
                        headers.push(parse_header_line(&buf[pos..])?);
                    }
                    return Ok(Some(Head {
                        start: first.text,
                        headers,
                        consumed: buf.len(),
                    }));
                }
                return Ok(None);
            }
        }
    }
}

fn check_mount(mount: &str) -> Result<String, NtripError> {
    let ok = !mount.is_empty()
        && mount.len() <= MAX_MOUNT_LEN
        && mount
            .bytes()
            .all(|b| b.is_ascii_graphic() && !b"/?#;\\\"".contains(&b));
    if ok {
        Ok(mount.to_string())
    } else {
        Err(NtripError::BadMount {
            mount: mount.chars().take(MAX_MOUNT_LEN + 1).collect(),
        })
    }
}

/// The mountpoint of a request target (`/MOUNT`, `http://host/MOUNT`,
/// optional `?query`); empty for the sourcetable.
fn target_mount(target: &str) -> Result<Option<String>, NtripError> {
    let mut path = target;
    if let Some(rest) = path
        .strip_prefix("http://")
        .or_else(|| path.strip_prefix("https://"))
    {
        path = rest.find('/').map_or("/", |i| &rest[i..]);
    }
    let path = path.split_once('?').map_or(path, |(p, _)| p);
    let path = path.strip_prefix('/').unwrap_or(path);
    if path.is_empty() {
        Ok(None)
    } else {
        check_mount(path).map(Some)
    }
}

fn decode_basic(value: &str) -> Result<Option<Credentials>, NtripError> {
    let (scheme, rest) = value.split_once(' ').unwrap_or((value, ""));
    if !scheme.eq_ignore_ascii_case("basic") {
        // Another scheme (Digest...): not ours to decode; the caster answers 401.
        return Ok(None);
    }
    let token = rest.trim();
    if token.is_empty() {
        return Err(NtripError::BadAuthorization {
            reason: "empty token",
        });
    }
    let raw = STANDARD
        .decode(token)
        .or_else(|_| base64::engine::general_purpose::STANDARD_NO_PAD.decode(token))
        .map_err(|_| NtripError::BadAuthorization {
            reason: "not base64",
        })?;
    let text = String::from_utf8(raw).map_err(|_| NtripError::BadAuthorization {
        reason: "not UTF-8",
    })?;
    let (user, password) = text.split_once(':').ok_or(NtripError::BadAuthorization {
        reason: "no ':' between user and password",
    })?;
    Ok(Some(Credentials::new(user, password)))
}

fn parse_http_version(v: &str) -> Result<(), NtripError> {
    if v == "HTTP/1.0" || v == "HTTP/1.1" {
        Ok(())
    } else {
        Err(NtripError::BadHttpVersion {
            version: v.chars().take(32).collect(),
        })
    }
}

/// Parses a client's request head (caster side). Returns the request and
/// the number of bytes of the head; bytes after it are the caller's.
pub fn parse_request(buf: &[u8]) -> Result<Parsed<NtripRequest>, NtripError> {
    let Some(head) = split_head(buf, false)? else {
        return Ok(Parsed::Incomplete);
    };
    let start = std::str::from_utf8(head.start).map_err(|_| NtripError::BadRequestLine {
        line: excerpt(head.start),
    })?;
    let bad_line = || NtripError::BadRequestLine {
        line: excerpt(head.start),
    };
    if start.bytes().any(|b| b < 0x20 || b == 0x7f) {
        return Err(bad_line());
    }
    let (method, rest) = start.split_once(' ').ok_or_else(bad_line)?;
    let headers = head.headers;
    let ntrip_v2 = match find_header(&headers, "Ntrip-Version") {
        None => false,
        Some(v) if v.eq_ignore_ascii_case("Ntrip/2.0") => true,
        Some(v) if v.eq_ignore_ascii_case("Ntrip/1.0") => false,
        Some(v) => {
            return Err(NtripError::UnsupportedNtripVersion {
                value: v.chars().take(32).collect(),
            })
        }
    };
    let mut credentials = match find_header(&headers, "Authorization") {
        Some(v) => decode_basic(v)?,
        None => None,
    };
    let (kind, version) = match method {
        "GET" | "POST" => {
            let mut parts = rest.split(' ');
            let (Some(target), Some(http), None) = (parts.next(), parts.next(), parts.next())
            else {
                return Err(bad_line());
            };
            parse_http_version(http)?;
            let mount = target_mount(target)?;
            let version = if ntrip_v2 {
                NtripVersion::V2
            } else {
                NtripVersion::V1
            };
            let kind = match (method, mount) {
                ("GET", None) => RequestKind::Sourcetable,
                ("GET", Some(mount)) => RequestKind::Stream { mount },
                (_, Some(mount)) => RequestKind::Source { mount },
                (_, None) => {
                    return Err(NtripError::BadMount {
                        mount: String::new(),
                    })
                }
            };
            // POST exists only in NTRIP 2.0.
            let version = if method == "POST" {
                NtripVersion::V2
            } else {
                version
            };
            (kind, version)
        }
        "SOURCE" => {
            // `SOURCE password /MOUNT`; RTKLIB writes the mount without `/`
            // and an empty password as two spaces.
            let (password, target) = rest.rsplit_once(' ').unwrap_or(("", rest));
            let mount = target_mount(target)?.ok_or(NtripError::BadMount {
                mount: String::new(),
            })?;
            credentials = Some(Credentials::new("", password));
            (RequestKind::Source { mount }, NtripVersion::V1)
        }
        _ => {
            return Err(NtripError::UnsupportedMethod {
                method: method.chars().take(32).collect(),
            })
        }
    };
    let is_v1_source = method == "SOURCE";
    let user_agent = find_header(&headers, "User-Agent")
        .or_else(|| find_header(&headers, "Source-Agent"))
        .map(str::to_string);
    let ntrip_str = find_header(&headers, "Ntrip-STR")
        .or_else(|| {
            if is_v1_source {
                find_header(&headers, "STR")
            } else {
                None
            }
        })
        .filter(|s| !s.is_empty())
        .map(str::to_string);
    let content_length = match find_header(&headers, "Content-Length") {
        Some(v) => Some(v.parse::<u64>().map_err(|_| NtripError::BadContentLength {
            value: v.chars().take(32).collect(),
        })?),
        None => None,
    };
    let chunked = find_header(&headers, "Transfer-Encoding").is_some_and(|v| {
        v.rsplit(',')
            .next()
            .is_some_and(|last| last.trim().eq_ignore_ascii_case("chunked"))
    });
    let request = NtripRequest {
        kind,
        version,
        credentials,
        user_agent,
        host: find_header(&headers, "Host").map(str::to_string),
        gga: find_header(&headers, "Ntrip-GGA")
            .filter(|s| !s.is_empty())
            .map(str::to_string),
        ntrip_str,
        chunked,
        content_length,
        headers,
    };
    Ok(Parsed::Complete {
        value: request,
        consumed: head.consumed,
    })
}

/// Who the caster is answering (v1 answers sources differently).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Rover,
    Source,
}

/// Every answer a caster gives to a request head.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reply<'a> {
    /// A rover's stream follows (v2: chunked).
    Stream,
    /// The sourcetable; `body` must end with `ENDSOURCETABLE\r\n`.
    Sourcetable { body: &'a str },
    /// A source may start sending.
    SourceAccepted,
    /// 401; for a v1 source `ERROR - Bad Password`.
    Unauthorized { realm: &'a str },
    /// 404; for a v1 source `ERROR - Mount Point Taken or Invalid`.
    NotFound,
    /// 400.
    BadRequest,
    /// 409: a source already feeds the mountpoint.
    MountInUse,
    /// 503.
    Unavailable,
}

fn push_line(out: &mut Vec<u8>, line: &str) {
    out.extend_from_slice(line.as_bytes());
    out.extend_from_slice(b"\r\n");
}

fn check_value(field: &'static str, value: &str) -> Result<(), NtripError> {
    if value.bytes().any(|b| (b < 0x20 && b != b'\t') || b == 0x7f) {
        Err(NtripError::InvalidValue { field })
    } else {
        Ok(())
    }
}

fn write_error(
    out: &mut Vec<u8>,
    version: NtripVersion,
    status: u16,
    reason: &str,
    realm: Option<&str>,
) {
    let body = format!("{status} {reason}\r\n");
    match version {
        NtripVersion::V1 => push_line(out, &format!("HTTP/1.0 {status} {reason}")),
        NtripVersion::V2 => {
            push_line(out, &format!("HTTP/1.1 {status} {reason}"));
            push_line(out, "Ntrip-Version: Ntrip/2.0");
        }
    }
    push_line(out, &format!("Server: {AGENT}"));
    if let Some(realm) = realm {
        let realm: String = realm
            .chars()
            .filter(|&c| c != '"' && !c.is_control())
            .collect();
        push_line(out, &format!("WWW-Authenticate: Basic realm=\"{realm}\""));
    }
    push_line(out, "Content-Type: text/plain");
    push_line(out, &format!("Content-Length: {}", body.len()));
    push_line(out, "Connection: close");
    push_line(out, "");
    out.extend_from_slice(body.as_bytes());
}

/// Writes the caster's answer to a request of `version` from a `role`.
pub fn write_reply(out: &mut Vec<u8>, version: NtripVersion, role: Role, reply: &Reply<'_>) {
    use NtripVersion::{V1, V2};
    let v1_source = version == V1 && role == Role::Source;
    match (reply, version) {
        // NTRIP 1.0 data follows the status line directly, as RTKLIB's and
        // BKG's casters answer: RTKLIB's client strips exactly
        // `ICY 200 OK\r\n` and would pass a blank line on as stream data.
        (Reply::Stream, V1) => push_line(out, "ICY 200 OK"),
        (Reply::Stream, V2) => {
            push_line(out, "HTTP/1.1 200 OK");
            push_line(out, "Ntrip-Version: Ntrip/2.0");
            push_line(out, &format!("Server: {AGENT}"));
            push_line(out, "Content-Type: gnss/data");
            push_line(out, "Transfer-Encoding: chunked");
            push_line(out, "Cache-Control: no-store, no-cache, max-age=0");
            push_line(out, "Pragma: no-cache");
            push_line(out, "Connection: close");
            push_line(out, "");
        }
        (Reply::Sourcetable { body }, _) => {
            if version == V1 {
                push_line(out, "SOURCETABLE 200 OK");
                push_line(out, &format!("Server: {AGENT}"));
                push_line(out, "Content-Type: text/plain");
            } else {
                push_line(out, "HTTP/1.1 200 OK");
                push_line(out, "Ntrip-Version: Ntrip/2.0");
                push_line(out, &format!("Server: {AGENT}"));
                push_line(out, "Content-Type: gnss/sourcetable");
            }
            push_line(out, &format!("Content-Length: {}", body.len()));
            push_line(out, "Connection: close");
            push_line(out, "");
            out.extend_from_slice(body.as_bytes());
        }
        // RTKLIB's source client looks for exactly `ICY 200 OK\r\n`.
        (Reply::SourceAccepted, V1) => push_line(out, "ICY 200 OK"),
        (Reply::SourceAccepted, V2) => {
            push_line(out, "HTTP/1.1 200 OK");
            push_line(out, "Ntrip-Version: Ntrip/2.0");
            push_line(out, &format!("Server: {AGENT}"));
            push_line(out, "Connection: close");
            push_line(out, "");
        }
        (Reply::Unauthorized { .. }, _) if v1_source => push_line(out, "ERROR - Bad Password"),
        (Reply::NotFound | Reply::MountInUse, _) if v1_source => {
            push_line(out, "ERROR - Mount Point Taken or Invalid")
        }
        (Reply::BadRequest, _) if v1_source => push_line(out, "ERROR - Bad Request"),
        (Reply::Unavailable, _) if v1_source => push_line(out, "ERROR - Service Unavailable"),
        (Reply::Unauthorized { realm }, _) => {
            write_error(out, version, 401, "Unauthorized", Some(realm))
        }
        (Reply::NotFound, _) => write_error(out, version, 404, "Not Found", None),
        (Reply::BadRequest, _) => write_error(out, version, 400, "Bad Request", None),
        (Reply::MountInUse, _) => write_error(out, version, 409, "Conflict", None),
        (Reply::Unavailable, _) => write_error(out, version, 503, "Service Unavailable", None),
    }
}

/// A rover's (or sourcetable) request, client side.
#[derive(Debug, Clone, Copy)]
pub struct GetRequest<'a> {
    pub version: NtripVersion,
    /// `host:port` for the `Host` header.
    pub host: &'a str,
    /// Empty for the sourcetable.
    pub mount: &'a str,
    pub credentials: Option<&'a Credentials>,
    /// A GGA sentence: v2 sends it as `Ntrip-GGA`, v1 right after the head.
    pub gga: Option<&'a str>,
    /// `User-Agent`; must start with `NTRIP` for v1 casters. Usually [`AGENT`].
    pub user_agent: &'a str,
}

/// Writes a `GET` request (and, for v1, the GGA line after the head).
pub fn write_get(out: &mut Vec<u8>, req: &GetRequest<'_>) -> Result<(), NtripError> {
    check_value("host", req.host)?;
    check_value("user agent", req.user_agent)?;
    if !req.mount.is_empty() {
        check_mount(req.mount)?;
    }
    let gga = req.gga.map(|g| g.trim_end_matches(['\r', '\n']));
    if let Some(g) = gga {
        check_value("gga", g)?;
    }
    let http = match req.version {
        NtripVersion::V1 => "HTTP/1.0",
        NtripVersion::V2 => "HTTP/1.1",
    };
    push_line(out, &format!("GET /{} {http}", req.mount));
    push_line(out, &format!("Host: {}", req.host));
    if req.version == NtripVersion::V2 {
        push_line(out, "Ntrip-Version: Ntrip/2.0");
    }
    push_line(out, &format!("User-Agent: {}", req.user_agent));
    if let Some(c) = req.credentials {
        push_line(out, &format!("Authorization: {}", c.basic_header_value()));
    }
    if let (NtripVersion::V2, Some(g)) = (req.version, gga) {
        push_line(out, &format!("Ntrip-GGA: {g}"));
    }
    push_line(out, "Accept: */*");
    push_line(out, "Connection: close");
    push_line(out, "");
    if let (NtripVersion::V1, Some(g)) = (req.version, gga) {
        push_line(out, g);
    }
    Ok(())
}

/// A station's upload request, client side.
#[derive(Debug, Clone, Copy)]
pub struct SourceRequest<'a> {
    pub version: NtripVersion,
    pub host: &'a str,
    pub mount: &'a str,
    /// v1 sends only the password; v2 both, as Basic authentication.
    pub credentials: &'a Credentials,
    /// An STR record for the caster's sourcetable (v2 `Ntrip-STR`, v1 `STR:`).
    pub ntrip_str: Option<&'a str>,
    pub agent: &'a str,
}

/// Writes a v1 `SOURCE` or v2 `POST` head. After a v2 head the data must be
/// sent chunked ([`crate::chunked::encode_chunk`]).
pub fn write_source(out: &mut Vec<u8>, req: &SourceRequest<'_>) -> Result<(), NtripError> {
    check_value("host", req.host)?;
    check_value("agent", req.agent)?;
    check_mount(req.mount)?;
    if let Some(s) = req.ntrip_str {
        check_value("ntrip str", s)?;
    }
    match req.version {
        NtripVersion::V1 => {
            let pw = &req.credentials.password;
            if pw.contains(' ') {
                return Err(NtripError::InvalidValue { field: "password" });
            }
            check_value("password", pw)?;
            push_line(out, &format!("SOURCE {pw} /{}", req.mount));
            push_line(out, &format!("Source-Agent: {}", req.agent));
            if let Some(s) = req.ntrip_str {
                push_line(out, &format!("STR: {s}"));
            }
            push_line(out, "");
        }
        NtripVersion::V2 => {
            push_line(out, &format!("POST /{} HTTP/1.1", req.mount));
            push_line(out, &format!("Host: {}", req.host));
            push_line(out, "Ntrip-Version: Ntrip/2.0");
            push_line(
                out,
                &format!("Authorization: {}", req.credentials.basic_header_value()),
            );
            push_line(out, &format!("User-Agent: {}", req.agent));
            if let Some(s) = req.ntrip_str {
                push_line(out, &format!("Ntrip-STR: {s}"));
            }
            push_line(out, "Content-Type: gnss/data");
            push_line(out, "Transfer-Encoding: chunked");
            push_line(out, "Connection: close");
            push_line(out, "");
        }
    }
    Ok(())
}

/// A caster's positive answer, as the client sees it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ServerReply {
    /// The stream follows (`ICY 200 OK`, or HTTP 200 with data).
    Stream {
        version: NtripVersion,
        chunked: bool,
    },
    /// A sourcetable follows (`SOURCETABLE 200 OK`, or HTTP 200
    /// `gnss/sourcetable`). A v1 caster also sends this for an unknown mount.
    Sourcetable {
        version: NtripVersion,
        content_length: Option<u64>,
        chunked: bool,
    },
    /// The source may start sending (`ICY 200 OK`, `OK`, HTTP 200).
    SourceAccepted { version: NtripVersion },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Mode {
    Get,
    GetAtEof,
    Source,
}

/// Parses a caster's answer to a `GET` (rover or sourcetable), returning the
/// bytes of the head consumed. `ICY 200 OK` may be followed by a blank
/// line, by header lines, or (RTKLIB's caster) directly by data; one more
/// byte decides which, so the result does not depend on how the input was
/// split. Error statuses need the whole head (for the realm); at end of
/// stream use [`parse_response_at_eof`].
pub fn parse_response(buf: &[u8]) -> Result<Parsed<ServerReply>, NtripError> {
    parse_response_mode(buf, Mode::Get)
}

/// [`parse_response`] when the caster has closed the connection: the end of
/// `buf` ends the head (RTKLIB's caster sends a bare
/// `HTTP/1.0 401 Unauthorized\r\n` and closes).
pub fn parse_response_at_eof(buf: &[u8]) -> Result<Parsed<ServerReply>, NtripError> {
    parse_response_mode(buf, Mode::GetAtEof)
}

/// Parses a caster's answer to a `SOURCE` or `POST`: an `ICY 200 OK` or `OK`
/// status line alone is complete (casters send nothing more to a source).
pub fn parse_source_response(buf: &[u8]) -> Result<Parsed<ServerReply>, NtripError> {
    parse_response_mode(buf, Mode::Source)
}

/// Looks at what follows an `ICY 200 OK` line at `pos`: optional header
/// lines, ended by a blank line or by the first byte that cannot start one.
/// `None` when the bytes so far do not decide.
fn icy_head_end(buf: &[u8], mut pos: usize, headers: &mut Vec<Header>) -> Option<usize> {
    loop {
        match buf.get(pos) {
            None => return None,
            Some(b'\n') => return Some(pos + 1),
            Some(b'\r') => {
                return match buf.get(pos + 1) {
                    None => None,
                    Some(b'\n') => Some(pos + 2),
                    Some(_) => Some(pos),
                }
            }
            Some(_) => {}
        }
        // A header line: token, ':', printable value, line end.
        let mut i = pos;
        while i < buf.len() && is_tchar(buf[i]) && i - pos < MAX_START_LINE {
            i += 1;
        }
        if i == buf.len() {
            return None;
        }
        if i == pos || buf[i] != b':' {
            return Some(pos);
        }
        match line_at(buf, pos) {
            Some(line) if line.text.len() <= MAX_START_LINE => match parse_header_line(line.text) {
                Ok(h) if headers.len() < MAX_HEADERS => {
                    headers.push(h);
                    pos = line.next;
                }
                _ => return Some(pos),
            },
            Some(_) => return Some(pos),
            None => {
                let tail = &buf[pos..];
                let printable = tail
                    .iter()
                    .all(|&b| (0x20..0x7f).contains(&b) || b == b'\t' || b == b'\r');
                if printable && tail.len() <= MAX_START_LINE {
                    return None;
                }
                return Some(pos);
            }
        }
    }
}

fn parse_response_mode(buf: &[u8], mode: Mode) -> Result<Parsed<ServerReply>, NtripError> {
    let eof = mode == Mode::GetAtEof;
    let limit = buf.len().min(MAX_START_LINE + 2);
    let first = match line_at(&buf[..limit], 0) {
        Some(l) => l,
        None if buf.len() > MAX_START_LINE => {
            return Err(NtripError::StartLineTooLong {
                max: MAX_START_LINE,
            })
        }
        None if eof && !buf.is_empty() => Line {
            text: buf,
            next: buf.len(),
        },
        None => return Ok(Parsed::Incomplete),
    };
    let status = first.text;
    let bad_status = || NtripError::BadStatusLine {
        line: excerpt(status),
    };
    let trimmed = std::str::from_utf8(status)
        .map_err(|_| bad_status())?
        .trim_end();
    if trimmed == "ICY 200 OK" {
        let version = NtripVersion::V1;
        let value = if mode == Mode::Source {
            ServerReply::SourceAccepted { version }
        } else {
            ServerReply::Stream {
                version,
                chunked: false,
            }
        };
        let consumed = match mode {
            Mode::Source => first.next,
            _ => match icy_head_end(buf, first.next, &mut Vec::new()) {
                Some(end) => end,
                None if eof => buf.len(),
                None => return Ok(Parsed::Incomplete),
            },
        };
        return Ok(Parsed::Complete { value, consumed });
    }
    if trimmed == "OK" {
        return Ok(Parsed::Complete {
            value: ServerReply::SourceAccepted {
                version: NtripVersion::V1,
            },
            consumed: first.next,
        });
    }
    if let Some(msg) = trimmed.strip_prefix("ERROR") {
        return Err(NtripError::SourceRejected {
            message: msg
                .trim_start_matches([' ', '-'])
                .chars()
                .take(80)
                .collect(),
        });
    }
    let is_sourcetable = trimmed == "SOURCETABLE 200 OK";
    let (status_code, reason) = if is_sourcetable {
        (200, "OK".to_string())
    } else {
        let mut parts = trimmed.splitn(3, ' ');
        let (Some(http), Some(code)) = (parts.next(), parts.next()) else {
            return Err(bad_status());
        };
        if !(http == "HTTP/1.0" || http == "HTTP/1.1") || code.len() != 3 {
            return Err(bad_status());
        }
        let code: u16 = code.parse().map_err(|_| bad_status())?;
        if code < 100 {
            return Err(bad_status());
        }
        (code, parts.next().unwrap_or("").chars().take(80).collect())
    };
    let Some(head) = split_head(buf, eof)? else {
        return Ok(Parsed::Incomplete);
    };
    let headers = head.headers;
    let version = match find_header(&headers, "Ntrip-Version") {
        Some(v) if v.eq_ignore_ascii_case("Ntrip/2.0") => NtripVersion::V2,
        _ => NtripVersion::V1,
    };
    let chunked = find_header(&headers, "Transfer-Encoding")
        .is_some_and(|v| v.to_ascii_lowercase().contains("chunked"));
    match status_code {
        200..=299 => {
            let content_type = find_header(&headers, "Content-Type").unwrap_or("");
            let value = if mode == Mode::Source {
                ServerReply::SourceAccepted { version }
            } else if is_sourcetable || content_type.eq_ignore_ascii_case("gnss/sourcetable") {
                let content_length = match find_header(&headers, "Content-Length") {
                    Some(v) => {
                        Some(v.parse::<u64>().map_err(|_| NtripError::BadContentLength {
                            value: v.chars().take(32).collect(),
                        })?)
                    }
                    None => None,
                };
                ServerReply::Sourcetable {
                    version,
                    content_length,
                    chunked,
                }
            } else {
                ServerReply::Stream { version, chunked }
            };
            Ok(Parsed::Complete {
                value,
                consumed: head.consumed,
            })
        }
        401 => Err(NtripError::Unauthorized {
            realm: find_header(&headers, "WWW-Authenticate").and_then(realm_of),
        }),
        404 => Err(NtripError::MountNotFound),
        status => Err(NtripError::HttpStatus { status, reason }),
    }
}

/// `Basic realm="x"` → `x`.
fn realm_of(challenge: &str) -> Option<String> {
    let lower = challenge.to_ascii_lowercase();
    let at = lower.find("realm=")? + "realm=".len();
    let rest = &challenge[at..];
    let value = match rest.strip_prefix('"') {
        Some(q) => q.split('"').next().unwrap_or(""),
        None => rest.split([',', ' ']).next().unwrap_or(""),
    };
    Some(value.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn complete<T>(p: Parsed<T>) -> (T, usize) {
        match p {
            Parsed::Complete { value, consumed } => (value, consumed),
            Parsed::Incomplete => panic!("incomplete"),
        }
    }

    #[test]
    fn parses_v1_get_with_lf_line_ends_and_odd_case() {
        let raw = b"GET /GARR0 HTTP/1.0\nuser-agent: NTRIP x\nAUTHORIZATION: basic dTpw\n\n$GPGGA";
        let (req, n) = complete(parse_request(raw).expect("valid"));
        assert_eq!(&raw[n..], b"$GPGGA");
        assert_eq!(req.version, NtripVersion::V1);
        assert_eq!(req.mount(), Some("GARR0"));
        assert_eq!(req.credentials, Some(Credentials::new("u", "p")));
    }

    #[test]
    fn partial_head_is_incomplete_at_every_length() {
        let raw = b"GET /M HTTP/1.1\r\nNtrip-Version: Ntrip/2.0\r\n\r\n";
        for n in 0..raw.len() {
            assert_eq!(parse_request(&raw[..n]), Ok(Parsed::Incomplete), "len {n}");
        }
        assert!(matches!(parse_request(raw), Ok(Parsed::Complete { .. })));
    }

    #[test]
    fn icy_head_ends_at_blank_line_after_headers_or_at_first_data_byte() {
        let with_headers = b"ICY 200 OK\r\nServer: NTRIP Caster\r\nDate: x\r\n\r\n\xd3\x00";
        let (_, n) = complete(parse_response(with_headers).expect("valid"));
        assert_eq!(&with_headers[n..], b"\xd3\x00");
        let bare = b"ICY 200 OK\r\n\xd3\x00\x13";
        let (_, n) = complete(parse_response(bare).expect("valid"));
        assert_eq!(n, 12);
        // A line that only looks like a header until its binary tail.
        let binary = b"ICY 200 OK\r\nAB:\x01\x02\r\n";
        let (_, n) = complete(parse_response(binary).expect("valid"));
        assert_eq!(n, 12);
        assert_eq!(parse_response(b"ICY 200 OK\r\n"), Ok(Parsed::Incomplete));
        assert_eq!(
            parse_response(b"ICY 200 OK\r\nServ"),
            Ok(Parsed::Incomplete)
        );
    }

    #[test]
    fn v1_stream_reply_is_the_bare_icy_status_line() {
        let mut out = Vec::new();
        write_reply(&mut out, NtripVersion::V1, Role::Rover, &Reply::Stream);
        assert_eq!(out, b"ICY 200 OK\r\n");
    }

    #[test]
    fn credentials_debug_hides_password() {
        let c = Credentials::new("fleet1", "topsecret");
        assert!(!format!("{c:?}").contains("topsecret"));
    }

    #[test]
    fn realm_is_read_from_challenge() {
        assert_eq!(
            realm_of("Basic realm=\"/CNRTK\""),
            Some("/CNRTK".to_string())
        );
    }
}
