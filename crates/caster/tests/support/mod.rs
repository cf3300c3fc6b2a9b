//! Test support for the caster integration tests: an in-process caster on
//! 127.0.0.1:0 listeners, NTRIP client helpers written with cnrtk-proto's
//! client-side writers/parsers, the real recorded streams of
//! `../shared/data` (`CNRTK_DATA`), and argon2id hashes for test users.
#![allow(dead_code)]

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use argon2::password_hash::{PasswordHasher, SaltString};
use cnrtk_caster::config::Config;
use cnrtk_caster::{Listeners, RunError, Settings};
use cnrtk_proto::chunked::ChunkedDecoder;
use cnrtk_proto::ntrip::{self, Credentials, GetRequest, NtripVersion, Parsed, ServerReply};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::mpsc;
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;

/// The shared data folder (`CNRTK_DATA`, default `../shared/data` from the
/// workspace root).
pub fn data_dir() -> PathBuf {
    match std::env::var_os("CNRTK_DATA") {
        Some(d) => PathBuf::from(d),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data"),
    }
}

/// A real 1 Hz multi-GNSS MSM7 recording (Mount Stromlo STR17, 502 epochs).
pub fn stream_file() -> PathBuf {
    data_dir().join("rtcm3/swiftnav_stromlo_2018-07-14/missing-beidou-STR17.rtcm3")
}

/// An argon2id PHC hash of `password` (default parameters, fixed salt).
pub fn phc(password: &str) -> String {
    let salt = SaltString::encode_b64(b"cnrtk-test-salt!").expect("salt");
    argon2::Argon2::default()
        .hash_password(password.as_bytes(), &salt)
        .expect("hash")
        .to_string()
}

/// The CRC-valid RTCM 3 frames of `bytes` (preamble, zero reserved bits,
/// length, CRC-24Q), found by a plain byte-wise search independent of the
/// caster's scanner: (offset, frame) pairs.
pub fn valid_frames(bytes: &[u8]) -> Vec<(usize, &[u8])> {
    let mut out = Vec::new();
    let mut i = 0;
    while i + 6 <= bytes.len() {
        if bytes[i] != 0xD3 || bytes[i + 1] & 0xFC != 0 {
            i += 1;
            continue;
        }
        let len = (usize::from(bytes[i + 1] & 3) << 8) | usize::from(bytes[i + 2]);
        let end = i + len + 6;
        if end <= bytes.len() {
            let c = &bytes[end - 3..end];
            let stated = (u32::from(c[0]) << 16) | (u32::from(c[1]) << 8) | u32::from(c[2]);
            if cnrtk_proto::crc::crc24q(&bytes[i..end - 3]) == stated {
                out.push((i, &bytes[i..end]));
                i = end;
                continue;
            }
        }
        i += 1;
    }
    out
}

/// A recording cut into upload writes: the bytes before the first frame,
/// then one write per epoch (frames up to the MSM with the multiple-message
/// bit clear), then whatever follows the last frame; and the bytes of every
/// frame back to back (what a rover must receive).
pub fn recording_writes(bytes: &[u8]) -> (Vec<Vec<u8>>, Vec<u8>, usize) {
    let frames = valid_frames(bytes);
    let mut writes = Vec::new();
    let first = frames.first().map_or(bytes.len(), |f| f.0);
    writes.push(bytes[..first].to_vec());
    let mut expected = Vec::new();
    let mut cur = Vec::new();
    let mut last_end = first;
    for (off, f) in &frames {
        // Bytes between frames (none in a clean recording) go with the epoch.
        cur.extend_from_slice(&bytes[last_end..*off]);
        cur.extend_from_slice(f);
        expected.extend_from_slice(f);
        last_end = off + f.len();
        let t = (u16::from(f[3]) << 4) | (u16::from(f[4]) >> 4);
        // DF393 is payload bit 54: byte 6, mask 0x02.
        if (1071..=1137).contains(&t) && f.len() > 10 && f[3 + 6] & 0x02 == 0 {
            writes.push(std::mem::take(&mut cur));
        }
    }
    cur.extend_from_slice(&bytes[last_end..]);
    writes.push(cur);
    (writes, expected, frames.len())
}

/// An in-process caster.
pub struct TestCaster {
    pub ntrip: SocketAddr,
    pub admin: SocketAddr,
    pub cancel: CancellationToken,
    pub reload: mpsc::Sender<Config>,
    pub task: JoinHandle<Result<(), RunError>>,
}

/// Parses `toml` (env from `env`) into a config.
pub fn config(toml: &str, env: &[(&str, &str)]) -> Config {
    let env: Vec<(String, String)> = env
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    Config::from_toml(toml, &data_dir(), &move |var| {
        env.iter().find(|(k, _)| k == var).map(|(_, v)| v.clone())
    })
    .unwrap_or_else(|e| panic!("test config invalid: {e}"))
}

impl TestCaster {
    pub async fn start(toml: &str, env: &[(&str, &str)]) -> TestCaster {
        let _ = tracing_subscriber::fmt()
            .with_env_filter(
                tracing_subscriber::EnvFilter::try_from_default_env()
                    .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
            )
            .with_test_writer()
            .try_init();
        let config = config(toml, env);
        let ntrip = TcpListener::bind("127.0.0.1:0").await.expect("bind ntrip");
        let admin = TcpListener::bind("127.0.0.1:0").await.expect("bind admin");
        let (ntrip_addr, admin_addr) = (
            ntrip.local_addr().expect("addr"),
            admin.local_addr().expect("addr"),
        );
        let cancel = CancellationToken::new();
        let (tx, rx) = mpsc::channel(2);
        let mut settings = Settings::new(config);
        settings.reload = Some(rx);
        settings.grace = Duration::from_secs(5);
        let task = tokio::spawn(cnrtk_caster::run(
            Listeners {
                ntrip: vec![ntrip],
                admin: Some(admin),
            },
            settings,
            cancel.clone(),
        ));
        TestCaster {
            ntrip: ntrip_addr,
            admin: admin_addr,
            cancel,
            reload: tx,
            task,
        }
    }

    /// Cancels and waits for a clean drain.
    pub async fn stop(self) {
        self.cancel.cancel();
        let r = tokio::time::timeout(Duration::from_secs(10), self.task)
            .await
            .expect("caster drains in time")
            .expect("caster task");
        r.expect("caster run ok");
    }

    /// `GET path` on the admin server: (status, body).
    pub async fn admin_get(&self, path: &str) -> (u16, String) {
        http_get(self.admin, path).await
    }

    /// The value of an unlabelled or labelled metric sample line prefix.
    pub async fn metric(&self, sample: &str) -> f64 {
        let (_, text) = self.admin_get("/metrics").await;
        text.lines()
            .find_map(|l| l.strip_prefix(sample)?.strip_prefix(' ')?.parse().ok())
            .unwrap_or_else(|| panic!("metric {sample} missing"))
    }

    /// Waits until `cond` on the metric holds.
    pub async fn wait_metric(&self, sample: &str, cond: impl Fn(f64) -> bool) -> f64 {
        for _ in 0..500 {
            let v = self.metric(sample).await;
            if cond(v) {
                return v;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        panic!("metric {sample} never reached the expected value");
    }
}

/// A plain HTTP/1.0 GET: (status, body).
pub async fn http_get(addr: SocketAddr, path: &str) -> (u16, String) {
    let mut s = TcpStream::connect(addr).await.expect("connect admin");
    s.write_all(format!("GET {path} HTTP/1.0\r\nHost: x\r\n\r\n").as_bytes())
        .await
        .expect("write");
    let mut buf = Vec::new();
    tokio::time::timeout(Duration::from_secs(10), s.read_to_end(&mut buf))
        .await
        .expect("admin answers")
        .expect("read");
    let text = String::from_utf8_lossy(&buf).into_owned();
    let status = text
        .split(' ')
        .nth(1)
        .and_then(|s| s.parse().ok())
        .expect("status");
    let body = text
        .split_once("\r\n\r\n")
        .map(|(_, b)| b.to_string())
        .unwrap_or_default();
    (status, body)
}

/// Sends raw bytes, reads everything until the caster closes.
pub async fn raw_exchange(addr: SocketAddr, bytes: &[u8], wait: Duration) -> Vec<u8> {
    let mut s = TcpStream::connect(addr).await.expect("connect");
    let _ = s.write_all(bytes).await;
    let mut buf = Vec::new();
    let _ = tokio::time::timeout(wait, s.read_to_end(&mut buf)).await;
    buf
}

/// A connected rover after a `200`/`ICY 200 OK`.
pub struct Rover {
    pub stream: TcpStream,
    pub chunked: Option<ChunkedDecoder>,
    /// Stream bytes (de-chunked) received so far.
    pub data: Vec<u8>,
}

/// What the caster answered a rover.
#[derive(Debug)]
pub enum Answer {
    Stream,
    Sourcetable(String),
    /// Status line and the whole answer.
    Refused(String),
}

/// Connects a rover; on a stream answer the rover is returned.
pub async fn connect_rover(
    addr: SocketAddr,
    mount: &str,
    user: &str,
    password: &str,
    version: NtripVersion,
    gga: Option<&str>,
) -> (Answer, Option<Rover>) {
    let mut stream = TcpStream::connect(addr).await.expect("connect rover");
    let creds = Credentials::new(user, password);
    let mut req = Vec::new();
    let host = addr.to_string();
    ntrip::write_get(
        &mut req,
        &GetRequest {
            version,
            host: &host,
            mount,
            credentials: Some(&creds),
            gga,
            user_agent: ntrip::AGENT,
        },
    )
    .expect("request");
    stream.write_all(&req).await.expect("send request");
    let mut buf = Vec::new();
    let mut tmp = [0u8; 4096];
    loop {
        let n = tokio::time::timeout(Duration::from_secs(10), stream.read(&mut tmp))
            .await
            .expect("caster answers")
            .expect("read");
        if n == 0 {
            let text = String::from_utf8_lossy(&buf).into_owned();
            return match ntrip::parse_response_at_eof(&buf) {
                Ok(Parsed::Complete {
                    value: ServerReply::Sourcetable { .. },
                    consumed,
                }) => (
                    Answer::Sourcetable(String::from_utf8_lossy(&buf[consumed..]).into_owned()),
                    None,
                ),
                _ => (Answer::Refused(text), None),
            };
        }
        buf.extend_from_slice(&tmp[..n]);
        // An NTRIP 1.0 stream starts right after `ICY 200 OK\r\n` (what
        // cnrtkd and RTKLIB's caster send); a client cannot wait for more.
        if version == NtripVersion::V1 && buf.starts_with(b"ICY 200 OK\r\n") {
            let mut rover = Rover {
                stream,
                chunked: None,
                data: Vec::new(),
            };
            let rest = buf[12..].to_vec();
            rover.absorb(&rest);
            return (Answer::Stream, Some(rover));
        }
        match ntrip::parse_response(&buf) {
            Ok(Parsed::Complete { value, consumed }) => match value {
                ServerReply::Stream { chunked, .. } => {
                    let mut rover = Rover {
                        stream,
                        chunked: chunked.then(ChunkedDecoder::new),
                        data: Vec::new(),
                    };
                    let rest = buf[consumed..].to_vec();
                    rover.absorb(&rest);
                    return (Answer::Stream, Some(rover));
                }
                ServerReply::Sourcetable { .. } => {
                    // Read the body to the end.
                    let mut rest = buf[consumed..].to_vec();
                    let _ =
                        tokio::time::timeout(Duration::from_secs(5), stream.read_to_end(&mut rest))
                            .await;
                    return (
                        Answer::Sourcetable(String::from_utf8_lossy(&rest).into_owned()),
                        None,
                    );
                }
                ServerReply::SourceAccepted { .. } => panic!("unexpected source answer"),
            },
            Ok(Parsed::Incomplete) => {}
            Err(_) => {
                let mut rest = buf.clone();
                let _ = tokio::time::timeout(Duration::from_secs(5), stream.read_to_end(&mut rest))
                    .await;
                return (
                    Answer::Refused(String::from_utf8_lossy(&rest).into_owned()),
                    None,
                );
            }
        }
    }
}

impl Rover {
    fn absorb(&mut self, bytes: &[u8]) {
        match self.chunked.as_mut() {
            Some(d) => {
                d.decode(bytes, &mut self.data).expect("valid chunked body");
            }
            None => self.data.extend_from_slice(bytes),
        }
    }

    /// Reads until `data` holds at least `n` bytes or `timeout` passes.
    pub async fn read_at_least(&mut self, n: usize, timeout: Duration) -> bool {
        let deadline = tokio::time::Instant::now() + timeout;
        let mut tmp = vec![0u8; 64 * 1024];
        while self.data.len() < n {
            match tokio::time::timeout_at(deadline, self.stream.read(&mut tmp)).await {
                Ok(Ok(0)) | Ok(Err(_)) | Err(_) => return false,
                Ok(Ok(k)) => {
                    let chunk = tmp[..k].to_vec();
                    self.absorb(&chunk);
                }
            }
        }
        true
    }

    /// Reads until the caster closes (or `timeout`); true if closed.
    pub async fn read_to_close(&mut self, timeout: Duration) -> bool {
        let deadline = tokio::time::Instant::now() + timeout;
        let mut tmp = vec![0u8; 64 * 1024];
        loop {
            match tokio::time::timeout_at(deadline, self.stream.read(&mut tmp)).await {
                Ok(Ok(0)) | Ok(Err(_)) => return true,
                Err(_) => return false,
                Ok(Ok(k)) => {
                    let chunk = tmp[..k].to_vec();
                    self.absorb(&chunk);
                }
            }
        }
    }
}

/// Uploads as an NTRIP v1 source; returns the stream after `ICY 200 OK`.
pub async fn upload_v1(addr: SocketAddr, mount: &str, password: &str) -> Result<TcpStream, String> {
    let mut s = TcpStream::connect(addr).await.expect("connect source");
    let creds = Credentials::new("", password);
    let mut req = Vec::new();
    let host = addr.to_string();
    ntrip::write_source(
        &mut req,
        &ntrip::SourceRequest {
            version: NtripVersion::V1,
            host: &host,
            mount,
            credentials: &creds,
            ntrip_str: None,
            agent: ntrip::AGENT,
        },
    )
    .expect("source request");
    s.write_all(&req).await.expect("send");
    let mut buf = Vec::new();
    let mut tmp = [0u8; 256];
    loop {
        let n = tokio::time::timeout(Duration::from_secs(10), s.read(&mut tmp))
            .await
            .expect("caster answers")
            .expect("read");
        if n == 0 {
            return Err(String::from_utf8_lossy(&buf).into_owned());
        }
        buf.extend_from_slice(&tmp[..n]);
        match ntrip::parse_source_response(&buf) {
            Ok(Parsed::Complete { .. }) => return Ok(s),
            Ok(Parsed::Incomplete) => {}
            Err(_) => return Err(String::from_utf8_lossy(&buf).into_owned()),
        }
    }
}

/// The metric families of a `/metrics` text (its `# TYPE` lines) that
/// docs/operations.md does not name. The page names them in backticks,
/// with or without the `cnrtk_` prefix, with `{a,b}` for alternatives and
/// `{label}` (no comma) for labels, possibly across a line break.
pub fn undocumented_metrics(metrics: &str) -> Vec<String> {
    let page = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/operations.md"),
    )
    .expect("read docs/operations.md");
    let mut named = std::collections::BTreeSet::new();
    for (i, span) in page.split('`').enumerate() {
        if i % 2 == 1 {
            let span: String = span.split_whitespace().collect();
            for name in expand_braces(&span) {
                named.insert(name.trim_start_matches("cnrtk_").to_string());
            }
        }
    }
    metrics
        .lines()
        .filter_map(|l| l.strip_prefix("# TYPE ")?.split(' ').next())
        .filter(|name| !named.contains(name.trim_start_matches("cnrtk_")))
        .map(str::to_string)
        .collect()
}

/// `a_{b,c}_d{label}` → `a_b_d`, `a_c_d` (a brace group without a comma
/// is a label and is dropped).
fn expand_braces(s: &str) -> Vec<String> {
    let Some(open) = s.find('{') else {
        return vec![s.to_string()];
    };
    let Some(len) = s[open..].find('}') else {
        return vec![s.to_string()];
    };
    let (head, group, tail) = (&s[..open], &s[open + 1..open + len], &s[open + len + 1..]);
    let choices: Vec<&str> = if group.contains(',') {
        group.split(',').collect()
    } else {
        vec![""]
    };
    choices
        .iter()
        .flat_map(|c| expand_braces(&format!("{head}{c}{tail}")))
        .collect()
}
