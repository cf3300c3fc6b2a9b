//! Clients nobody here wrote: RTKLIB `str2str` uploads a real recording into
//! the caster as an NTRIP 1.0 source (`-out ntrips://`), `str2str` as an
//! NTRIP rover (`-in ntrip://` with `-p`/`-n`, so it sends GGA) and
//! pygnssutils' `GNSSNTRIPClient` (NTRIP 2.0, chunked, and NTRIP 1.0 after
//! our bare `ICY 200 OK\r\n`; its own GGA lines would be written into its
//! output, so it sends none here) receive the relayed frames byte-identical,
//! and `curl` gets the sourcetable. RTKLIB, Python
//! with pygnssutils and curl must be installed: the test fails otherwise.

mod support;

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

// The uploader's stdin is written from a plain thread while the test's
// runtime serves the caster.

use support::*;

const PYGNSSUTILS_CLIENT: &str = r#"
import sys, time
from pygnssutils import GNSSNTRIPClient
host, port, mount, user, pw, out, version = sys.argv[1:8]
with open(out, "wb") as f:
    c = GNSSNTRIPClient()
    c.run(server=host, port=int(port), https=0, mountpoint=mount, version=version,
          ntripuser=user, ntrippassword=pw, ggainterval=-1, output=f)
    t0 = time.time()
    last, since = 0, time.time()
    while time.time() - t0 < 60:
        f.flush()
        if f.tell() != last:
            last, since = f.tell(), time.time()
        elif last > 0 and time.time() - since > 3:
            break
        time.sleep(0.05)
    c.stop()
    time.sleep(0.2)
"#;

struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn spawn(cmd: &mut Command, what: &str) -> Killed {
    Killed(
        cmd.stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("{what} must be installed: {e}")),
    )
}

async fn wait_for_size(path: &Path, n: usize, timeout: Duration) -> usize {
    let t0 = Instant::now();
    loop {
        let len = std::fs::metadata(path)
            .map(|m| m.len() as usize)
            .unwrap_or(0);
        if len >= n || t0.elapsed() > timeout {
            return len;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rtklib_and_pygnssutils_receive_a_str2str_upload_byte_identical() {
    let recording = stream_file();
    let file = std::fs::read(&recording).expect("recording (CNRTK_DATA)");
    // The first 150 epochs (pygnssutils parses every message in Python and
    // needs seconds for them).
    let (all_writes, _, _) = recording_writes(&file);
    let writes: Vec<Vec<u8>> = all_writes[..151].to_vec();
    let expected: Vec<u8> = writes[1..].concat();
    assert_eq!(
        valid_frames(&expected)
            .iter()
            .map(|(_, f)| f.len())
            .sum::<usize>(),
        expected.len()
    );
    let toml = format!(
        r#"
[limits]
rover_max_lag_s = 120.0
rover_queue_bytes = 4194304

[[station]]
id = "STR17"
source = {{ upload = "STR17", password_env = "UP_PW" }}

[[mount]]
name = "STR17_0"
kind = "station"
station = "STR17"

[[user]]
name = "rover"
password_hash = "{}"
mounts = ["STR17_0"]
"#,
        phc("rover-pw")
    );
    let caster = TestCaster::start(&toml, &[("UP_PW", "uploadpw")]).await;
    let port = caster.ntrip.port();
    let dir = std::env::temp_dir().join(format!("cnrtk-realclients-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let rtklib_out = dir.join("str2str-rover.rtcm3");
    let _ = std::fs::remove_file(&rtklib_out);

    // Rovers first.
    let _rtklib_rover = spawn(
        Command::new("str2str").args([
            "-in",
            &format!("ntrip://rover:rover-pw@127.0.0.1:{port}/STR17_0"),
            "-p",
            "-35.3",
            "149.0",
            "760",
            "-n",
            "1000",
            "-out",
            &format!("file://{}", rtklib_out.display()),
        ]),
        "RTKLIB str2str",
    );
    caster
        .wait_metric("cnrtk_rovers{mount=\"STR17_0\"}", |v| v == 1.0)
        .await;

    // The real uploader, fed the recording on stdin one epoch every 40 ms
    // (str2str forwards what it reads; a raw file would be read in one go
    // and overflow its non-blocking socket). `-s 60000`: str2str drops an
    // NTRIP server connection that receives nothing for `-s` ms.
    let mut uploader = Killed(
        Command::new("str2str")
            .args([
                "-s",
                "60000",
                "-out",
                &format!("ntrips://:uploadpw@127.0.0.1:{port}/STR17"),
            ])
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("RTKLIB str2str must be installed"),
    );
    let mut stdin = uploader.0.stdin.take().expect("stdin");
    caster
        .wait_metric("cnrtk_upload_sessions_total", |v| v == 1.0)
        .await;
    let feeder = std::thread::spawn(move || {
        use std::io::Write;
        for w in &writes {
            stdin.write_all(w).expect("feed str2str");
            stdin.flush().expect("flush");
            std::thread::sleep(Duration::from_millis(40));
        }
        stdin
    });
    // pygnssutils joins the live stream: its client throws away the first
    // data it reads after the response head (gnssntripclient `_do_request`),
    // so it is started once the stream runs and must receive a whole-epoch
    // tail of the stream, byte-identical.
    caster
        .wait_metric("cnrtk_station_epochs_total{station=\"STR17\"}", |v| {
            v >= 10.0
        })
        .await;
    let py_rovers: Vec<(&str, std::path::PathBuf, Killed)> = ["2.0", "1.0"]
        .into_iter()
        .map(|version| {
            let out = dir.join(format!("pygnssutils-rover-{version}.rtcm3"));
            let _ = std::fs::remove_file(&out);
            let child = spawn(
                Command::new("python3").args([
                    "-c",
                    PYGNSSUTILS_CLIENT,
                    "127.0.0.1",
                    &port.to_string(),
                    "STR17_0",
                    "rover",
                    "rover-pw",
                    &out.display().to_string(),
                    version,
                ]),
                "python3 with pygnssutils",
            );
            (version, out, child)
        })
        .collect();
    let n = expected.len();
    let got_rtklib = wait_for_size(&rtklib_out, n, Duration::from_secs(60)).await;
    assert_eq!(got_rtklib, n, "str2str rover bytes");
    assert!(
        std::fs::read(&rtklib_out).expect("read") == expected,
        "str2str rover output differs from the recording's frames"
    );
    let boundaries: Vec<usize> = all_writes[1..151]
        .iter()
        .scan(0, |acc, w| {
            let b = *acc;
            *acc += w.len();
            Some(b)
        })
        .collect();
    for (version, out, mut child) in py_rovers {
        let py_bytes = loop {
            // The script ends 3 s after its output stops growing.
            if let Some(status) = child.0.try_wait().expect("wait") {
                assert!(
                    status.success(),
                    "pygnssutils NTRIP {version} client failed"
                );
                break std::fs::read(&out).expect("pygnssutils output");
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        };
        let start = expected.len() - py_bytes.len().min(expected.len());
        assert!(
            py_bytes.len() >= expected.len() / 3,
            "pygnssutils NTRIP {version} got only {} bytes",
            py_bytes.len()
        );
        assert!(
            boundaries.contains(&start),
            "pygnssutils NTRIP {version} output does not start at an epoch"
        );
        assert!(
            py_bytes[..] == expected[start..],
            "pygnssutils NTRIP {version} output differs from the recording's frames"
        );
    }
    assert_eq!(
        caster.metric("cnrtk_upload_sessions_total").await,
        1.0,
        "one str2str upload session for the whole recording"
    );
    let _stdin = feeder.join().expect("feeder");
    caster
        .wait_metric("cnrtk_gga_received_total", |v| v >= 1.0)
        .await;
    assert_eq!(caster.metric("cnrtk_gga_malformed_total").await, 0.0);

    // curl gets the sourcetable (NTRIP 2.0 and, as HTTP/0.9, NTRIP 1.0).
    let out = Command::new("curl")
        .args([
            "-s",
            "-H",
            "Ntrip-Version: Ntrip/2.0",
            &format!("http://127.0.0.1:{port}/"),
        ])
        .output()
        .expect("curl must be installed");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("STR;STR17_0;STR17;RTCM 3.3;"), "{text}");
    assert!(text.trim_end().ends_with("ENDSOURCETABLE"), "{text}");
    let out = Command::new("curl")
        .args(["-s", "--http0.9", &format!("http://127.0.0.1:{port}/")])
        .output()
        .expect("curl");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.starts_with("SOURCETABLE 200 OK"), "{text}");
    assert!(text.contains("STR;STR17_0;"), "{text}");
    let _ = std::fs::remove_dir_all(&dir);
    caster.stop().await;
}
