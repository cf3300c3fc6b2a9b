//! `cnrtk sim` live output: the metro2 simulation streamed while it runs —
//! uploaded (NTRIP 1 `SOURCE`, NTRIP 2 chunked `POST`) into a minimal
//! source-accepting caster written here on cnrtk-proto's request parser, and
//! served by the built-in caster to an NTRIP 2 rover — delivers to each
//! station's mountpoint exactly the bytes of the `ID.rtcm3` file the same
//! run writes; users only with `--live-users`; pacing follows `--speed`; a
//! refused upload ends the run with the caster's answer.

use cnrtk_proto::chunked::ChunkedDecoder;
use cnrtk_proto::ntrip::{
    self, Credentials, GetRequest, NtripRequest, NtripVersion, Parsed, Reply, RequestKind, Role,
    ServerReply,
};
use cnrtk_tools::replay::Output;
use cnrtk_tools::sim::layout::metro2;
use cnrtk_tools::sim::live::{simulate_live, LiveOptions};
use cnrtk_tools::sim::SimOptions;
use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

const PASSWORD: &str = "live-upload-pw";
const PW_VAR: &str = "CNRTK_SIM_LIVE_TEST_PW";

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cnrtk-sim-live-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// `id → kind` from the run's `receivers.csv`.
fn receivers(dir: &Path) -> BTreeMap<String, String> {
    let text = std::fs::read_to_string(dir.join("receivers.csv")).expect("receivers.csv");
    text.lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[0].to_string(), f[1].to_string())
        })
        .collect()
}

fn read_head(conn: &mut TcpStream) -> (NtripRequest, Vec<u8>) {
    let mut buf = Vec::new();
    let mut chunk = [0u8; 4096];
    loop {
        let n = conn.read(&mut chunk).expect("read head");
        assert!(n > 0, "closed before a full head");
        buf.extend_from_slice(&chunk[..n]);
        if let Parsed::Complete { value, consumed } =
            ntrip::parse_request(&buf).expect("valid head")
        {
            return (value, buf[consumed..].to_vec());
        }
    }
}

/// What the test caster received on one source connection.
#[derive(Debug)]
struct Upload {
    mount: String,
    version: NtripVersion,
    body: Vec<u8>,
}

/// A caster accepting `connections` source uploads concurrently, each read
/// to its end; with `refuse` every upload is answered 401.
fn caster(connections: usize, refuse: bool) -> (String, JoinHandle<Vec<Upload>>) {
    let l = TcpListener::bind("127.0.0.1:0").expect("bind");
    let addr = l.local_addr().expect("addr").to_string();
    let h = std::thread::spawn(move || {
        let mut readers = Vec::new();
        for _ in 0..connections {
            let (mut conn, _) = l.accept().expect("accept");
            readers.push(std::thread::spawn(move || {
                conn.set_read_timeout(Some(Duration::from_secs(60)))
                    .expect("timeout");
                let (request, rest) = read_head(&mut conn);
                let RequestKind::Source { mount } = &request.kind else {
                    panic!("not a source request: {request:?}");
                };
                let ok = !refuse
                    && request.credentials.as_ref().map(|c| c.password.as_str()) == Some(PASSWORD);
                let reply = if ok {
                    Reply::SourceAccepted
                } else {
                    Reply::Unauthorized { realm: "test" }
                };
                let mut out = Vec::new();
                ntrip::write_reply(&mut out, request.version, Role::Source, &reply);
                conn.write_all(&out).expect("reply");
                let mut raw = rest;
                if ok {
                    conn.read_to_end(&mut raw).expect("read body");
                } else {
                    raw.clear();
                }
                let body = if request.chunked {
                    let mut d = ChunkedDecoder::new();
                    let mut body = Vec::new();
                    d.decode(&raw, &mut body).expect("valid chunked body");
                    assert!(d.is_done(), "chunked body ends with the last chunk");
                    body
                } else {
                    raw
                };
                Upload {
                    mount: mount.clone(),
                    version: request.version,
                    body,
                }
            }));
        }
        readers
            .into_iter()
            .map(|r| r.join().expect("reader"))
            .collect()
    });
    (addr, h)
}

fn sim_cli(dir: &Path, extra: &[&str]) -> std::process::Output {
    let child = Command::new(env!("CARGO_BIN_EXE_cnrtk"))
        .env(PW_VAR, PASSWORD)
        .args([
            "sim",
            "--layout",
            "metro2",
            "--seed",
            "7",
            "--duration",
            "60",
        ])
        .arg("--out")
        .arg(dir)
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run cnrtk sim");
    let t0 = Instant::now();
    let mut child = child;
    loop {
        if child.try_wait().expect("wait").is_some() {
            return child.wait_with_output().expect("output");
        }
        if t0.elapsed() > Duration::from_secs(90) {
            let _ = child.kill();
            panic!("cnrtk sim did not finish: {:?}", child.wait_with_output());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn assert_uploads_equal_files(dir: &Path, uploads: &[Upload], want: &[String]) {
    let mut got: Vec<&str> = uploads.iter().map(|u| u.mount.as_str()).collect();
    got.sort();
    assert_eq!(got, want, "one upload per mount");
    for u in uploads {
        let file = std::fs::read(dir.join(format!("{}.rtcm3", u.mount))).expect("rtcm3 file");
        assert!(file.len() > 10_000, "{}: {} bytes", u.mount, file.len());
        assert!(
            u.body == file,
            "{}: received {} bytes, file has {}",
            u.mount,
            u.body.len(),
            file.len()
        );
    }
}

#[test]
fn uploads_each_station_live_as_its_rtcm3_file() {
    let rx = receivers_of_metro2();
    let stations: Vec<String> = rx
        .iter()
        .filter(|(_, k)| k.as_str() == "station")
        .map(|(id, _)| id.clone())
        .collect();
    assert_eq!(stations.len(), 4);

    // NTRIP 1 SOURCE, paced: 60 s of data at 30× take about 2 s.
    let dir = scratch("v1");
    let (addr, h) = caster(stations.len(), false);
    let t0 = Instant::now();
    let out = sim_cli(
        &dir,
        &["--upload", &addr, "--password-env", PW_VAR, "--speed", "30"],
    );
    let wall_s = t0.elapsed().as_secs_f64();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let uploads = h.join().expect("caster");
    assert!(uploads.iter().all(|u| u.version == NtripVersion::V1));
    assert_uploads_equal_files(&dir, &uploads, &stations);
    assert!(wall_s > 1.9, "60 s at 30× took only {wall_s:.2} s");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let summary: serde_json::Value =
        serde_json::from_str(stdout.lines().last().expect("summary")).expect("JSON");
    assert_eq!(summary["live"]["mounts"], 4, "{summary}");
    assert_eq!(summary["live"]["epochs"], 61, "{summary}");
    assert_eq!(summary["live"]["dropped"], 0, "{summary}");

    // NTRIP 2 chunked POST as fast as accepted, users included.
    let dir = scratch("v2");
    let mut mounts: Vec<String> = rx
        .iter()
        .filter(|(_, k)| k.as_str() != "vehicle")
        .map(|(id, _)| id.clone())
        .collect();
    mounts.sort();
    let (addr, h) = caster(mounts.len(), false);
    let out = sim_cli(
        &dir,
        &[
            "--upload",
            &addr,
            "--password-env",
            PW_VAR,
            "--speed",
            "0",
            "--ntrip-version",
            "2",
            "--live-users",
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let uploads = h.join().expect("caster");
    assert!(uploads.iter().all(|u| u.version == NtripVersion::V2));
    assert_uploads_equal_files(&dir, &uploads, &mounts);
}

#[test]
fn a_refused_upload_ends_the_run_with_the_casters_answer() {
    let dir = scratch("refused");
    let (addr, h) = caster(4, true);
    let out = sim_cli(
        &dir,
        &["--upload", &addr, "--password-env", PW_VAR, "--speed", "0"],
    );
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("the caster refused the upload") && err.contains("Bad Password"),
        "{err}"
    );
    drop(h);
    // Live options without a destination are refused up front.
    let out = sim_cli(&scratch("nodest"), &["--speed", "2"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--upload"));
}

#[test]
fn serves_a_station_mount_to_an_ntrip2_rover_as_its_rtcm3_file() {
    let dir = scratch("serve");
    let listener = TcpListener::bind("127.0.0.1:0").expect("bind");
    let addr = listener.local_addr().expect("addr").to_string();
    let mut opts = SimOptions::new(metro2(), 11, dir.clone());
    opts.duration_s = 60.0;
    let mut live = LiveOptions::new(Output::Serve {
        listener,
        password: Some(PASSWORD.into()),
    });
    live.speed = 0.0;
    let sim = std::thread::spawn(move || simulate_live(&opts, live));

    let mount = metro2().stations[1].id.clone();
    let mut conn = TcpStream::connect(&addr).expect("connect");
    conn.set_read_timeout(Some(Duration::from_secs(60)))
        .expect("timeout");
    let creds = Credentials::new("rover", PASSWORD);
    let mut req = Vec::new();
    ntrip::write_get(
        &mut req,
        &GetRequest {
            version: NtripVersion::V2,
            host: &addr,
            mount: &mount,
            credentials: Some(&creds),
            gga: None,
            user_agent: ntrip::AGENT,
        },
    )
    .expect("request");
    conn.write_all(&req).expect("send");
    let mut raw = Vec::new();
    conn.read_to_end(&mut raw).expect("read stream");
    let (reply, consumed) = match ntrip::parse_response(&raw).expect("answer") {
        Parsed::Complete { value, consumed } => (value, consumed),
        Parsed::Incomplete => panic!("no complete answer"),
    };
    assert!(
        matches!(reply, ServerReply::Stream { chunked: true, .. }),
        "{reply:?}"
    );
    let mut d = ChunkedDecoder::new();
    let mut body = Vec::new();
    d.decode(&raw[consumed..], &mut body).expect("chunked");
    let (summary, stats) = sim.join().expect("sim thread").expect("simulation");
    assert_eq!(summary.epochs, 61);
    assert_eq!(stats.mounts, 4);
    // Every epoch of the listened-to mount delivered; the three mounts
    // nobody listens to count as not delivered.
    assert_eq!(stats.packets, 4 * 61, "{stats:?}");
    assert_eq!(stats.dropped, 3 * 61, "{stats:?}");
    let file = std::fs::read(dir.join(format!("{mount}.rtcm3"))).expect("file");
    assert!(file.len() > 10_000);
    assert!(
        body == file,
        "served {} bytes, file {}",
        body.len(),
        file.len()
    );
}

/// The receivers of the metro2 layout, from a files-only run.
fn receivers_of_metro2() -> BTreeMap<String, String> {
    let dir = scratch("files");
    let mut o = SimOptions::new(metro2(), 7, dir.clone());
    o.duration_s = 1.0;
    cnrtk_tools::sim::simulate(&o).expect("simulate");
    receivers(&dir)
}
