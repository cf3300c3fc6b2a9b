//! Validation of the cnrtkd configuration: every problem of a file is
//! reported at once with its section, key and line; each rule of
//! docs/config.md rejects what it should and accepts what it should.

mod config_support;

use std::process::Command;
use std::time::Duration;

use cnrtk_caster::config::*;
use config_support::*;

/// A file with many independent problems, one per line below.
const BROKEN: &str = r#"
bogus_top = 1

[caster]
listen = ["0.0.0.0:99999", "127.0.0.1:2101"]

[limits]
reconnect_backoff_min_s = 100.0
reconnect_backoff_max_s = 10.0

[engine]
leveling = "all"
interpolation = "kriging"

[log]
format = "xml"

[[station]]
id = "GARR"
position_ecef_m = [0.0, 0.0, 0.0]
source = { ntrip = "ntrip://u:pw@host/GARR0", version = 3 }

[[station]]
id = "CREU"
source = { upload = "CREU", tcp = "h:1" }

[[station]]
id = "CREU"
sorce = { upload = "CREU" }

[[station]]
id = "EBRE"
source = { upload = "EBRE", password_env = "CNRTK_TEST_UNSET_VAR" }

[[network]]
id = "N1"
master = "GARR"
auxiliaries = ["GARR", "XXXX"]

[[mount]]
name = "M1"
kind = "station"
station = "NOPE"

[[mount]]
name = "M2"
kind = "vrs"
format = "msm5"

[[user]]
name = "u1"
password_hash = "not-a-hash"
mounts = ["M1", "MISSING"]
"#;

/// (fragments that one printed problem must contain) for each problem of BROKEN.
const BROKEN_PROBLEMS: &[&[&str]] = &[
    &["top level, line 2", "unknown key `bogus_top`"],
    &[
        "[caster], line 5",
        "listen[0]",
        "\"0.0.0.0:99999\" is not a socket address",
    ],
    &[
        "[limits], line 8",
        "reconnect_backoff_min_s",
        "must not exceed `reconnect_backoff_max_s`",
    ],
    &[
        "[engine], line 12",
        "leveling",
        "\"all\" is not one of \"master\", \"off\"",
    ],
    &[
        "[engine], line 13",
        "interpolation",
        "\"kriging\" is not one of \"linear\", \"idw\"",
    ],
    &["[log], line 16", "format", "\"xml\""],
    &[
        "[[station]] #1 (id \"GARR\"), line 20",
        "position_ecef_m",
        "not on the Earth's surface",
    ],
    &[
        "[[station]] #1 (id \"GARR\"), line 21",
        "source.ntrip",
        "a password in the URL is not allowed",
    ],
    &[
        "[[station]] #1 (id \"GARR\"), line 21",
        "source.version",
        "3 is not one of 1, 2",
    ],
    &[
        "[[station]] #2 (id \"CREU\")",
        "source",
        "exactly one of",
        "found `upload` and `tcp`",
    ],
    &[
        "[[station]] #3 (id \"CREU\")",
        "duplicate station id \"CREU\" (first in #2)",
    ],
    &[
        "[[station]] #3 (id \"CREU\"), line 29",
        "unknown field `sorce`",
    ],
    &[
        "[[station]] #4 (id \"EBRE\")",
        "source.password_env",
        "CNRTK_TEST_UNSET_VAR is not set",
    ],
    &[
        "[[network]] #1 (id \"N1\")",
        "auxiliaries[0]",
        "master \"GARR\" is also listed as an auxiliary",
    ],
    &[
        "[[network]] #1 (id \"N1\")",
        "auxiliaries[1]",
        "unknown station \"XXXX\"",
    ],
    &[
        "[[network]] #1 (id \"N1\")",
        "at least 2 auxiliaries, found 1",
    ],
    &[
        "[[mount]] #1 (name \"M1\"), line 43",
        "station",
        "unknown station \"NOPE\"",
    ],
    &[
        "[[mount]] #2 (name \"M2\"), line 48",
        "format",
        "\"msm5\" is not one of \"msm7\", \"msm4\"",
    ],
    &[
        "[[user]] #1 (name \"u1\"), line 52",
        "password_hash",
        "not an argon2id PHC string",
    ],
    &[
        "[[user]] #1 (name \"u1\"), line 53",
        "mounts[1]",
        "unknown mount \"MISSING\"",
    ],
];

#[test]
fn reports_every_problem_of_a_file_at_once() {
    let problems = problems(BROKEN, &[]);
    for fragments in BROKEN_PROBLEMS {
        assert_problem(&problems, fragments);
    }
    assert_eq!(
        problems.len(),
        BROKEN_PROBLEMS.len(),
        "unexpected extra problems:\n{}",
        problems.join("\n")
    );
}

#[test]
fn check_config_exits_64_and_prints_every_problem() {
    let dir = std::env::temp_dir().join(format!("cnrtk-config-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let path = dir.join("broken.toml");
    std::fs::write(&path, BROKEN).expect("write");
    let out = Command::new(env!("CARGO_BIN_EXE_cnrtkd"))
        .arg("--check-config")
        .arg(&path)
        .env_remove("CNRTK_TEST_UNSET_VAR")
        .output()
        .expect("cnrtkd runs");
    std::fs::remove_dir_all(&dir).ok();
    assert_eq!(out.status.code(), Some(64));
    let stderr = String::from_utf8_lossy(&out.stderr);
    let lines: Vec<String> = stderr.lines().map(str::to_string).collect();
    assert!(
        stderr.contains(&format!(
            "{} problems in the configuration",
            BROKEN_PROBLEMS.len()
        )),
        "{stderr}"
    );
    for fragments in BROKEN_PROBLEMS {
        assert_problem(&lines, fragments);
    }
}

#[test]
fn check_config_exits_64_on_a_missing_file_and_bad_usage() {
    let out = Command::new(env!("CARGO_BIN_EXE_cnrtkd"))
        .args(["--check-config", "/nonexistent/cnrtkd.toml"])
        .output()
        .expect("cnrtkd runs");
    assert_eq!(out.status.code(), Some(64));
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot read"));
    for args in [&["--check-config"][..], &["--bogus"], &[]] {
        let out = Command::new(env!("CARGO_BIN_EXE_cnrtkd"))
            .args(args)
            .output()
            .expect("cnrtkd runs");
        assert_eq!(out.status.code(), Some(64), "{args:?}");
    }
    // `--demo` runs until stopped (tests/demo.rs); a bad demo option is usage.
    let out = Command::new(env!("CARGO_BIN_EXE_cnrtkd"))
        .args(["--demo", "--bogus"])
        .output()
        .expect("cnrtkd runs");
    assert_eq!(out.status.code(), Some(64));
}

#[test]
fn syntax_error_reports_line_and_column() {
    let text = "[caster]\nlisten = [\"0.0.0.0:2101\"\nadmin_listen = 3\n";
    let problems = problems(text, &[]);
    assert_eq!(problems.len(), 1, "{problems:?}");
    assert!(
        problems[0].starts_with("TOML syntax: line 3, column "),
        "{}",
        problems[0]
    );

    let problems = problems_of("[caster]\nname = \"a\"\nname = \"b\"\n");
    assert!(problems[0].contains("line 3"), "{problems:?}");
}

fn problems_of(text: &str) -> Vec<String> {
    problems(text, UPLOAD_ENV)
}

#[test]
fn unknown_keys_are_named_in_every_section() {
    let base = valid_base();
    for (insert_after, section) in [
        ("", "[caster]"),
        ("", "[admin]"),
        ("", "[limits]"),
        ("", "[engine]"),
        ("", "[log]"),
        ("id = \"MATA\"\n", "[[station]] #2 (id \"MATA\")"),
        ("id = \"N1\"\n", "[[network]] #1 (id \"N1\")"),
        ("name = \"VRS\"\n", "[[mount]] #1 (name \"VRS\")"),
        ("name = \"fleet1\"\n", "[[user]] #1 (name \"fleet1\")"),
    ] {
        let text = if insert_after.is_empty() {
            format!("{}\nspeling_mistake = 1\n{base}", section)
        } else {
            base.replacen(
                insert_after,
                &format!("{insert_after}speling_mistake = 1\n"),
                1,
            )
        };
        let problems = problems_of(&text);
        assert_eq!(problems.len(), 1, "{section}: {problems:?}");
        assert_problem(&problems, &[section, "unknown field `speling_mistake`"]);
    }
    let text = valid_base().replace(
        "upload = \"MATA\",",
        "upload = \"MATA\", pasword_env = \"X\",",
    );
    assert_problem(
        &problems_of(&text),
        &[
            "[[station]] #2 (id \"MATA\")",
            "unknown field `pasword_env`",
        ],
    );
}

#[test]
fn valid_base_loads_with_typed_values() {
    let config = parse_with(&valid_base(), UPLOAD_ENV).expect("valid");
    let garr = &config.stations["GARR"];
    assert_eq!(
        garr.position_ecef_m,
        Some([4796983.5767, 160309.1177, 4187340.3773])
    );
    match &garr.source {
        Source::Upload(UploadSource {
            mount,
            auth: UploadAuth::Password(pw),
        }) => {
            assert_eq!(mount, "GARR");
            assert_eq!(pw.expose(), "upload-secret-value");
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(
        config.networks["N1"].stations().collect::<Vec<_>>(),
        ["GARR", "MATA", "CREU"]
    );
    assert_eq!(
        config.mounts["VRS"].kind,
        MountKind::Vrs {
            format: MsmFormat::Msm7,
            networks: vec![],
            snap_m: 0.0,
            switch_margin_m: 5000.0,
            dwell: Duration::from_secs(60),
            arp_interval: Duration::from_secs(10),
        }
    );
    assert_eq!(config.engine.leveling, Leveling::Master);
    assert_eq!(config.engine.interpolation, Interpolation::Linear);
    assert_eq!(config.limits.reconnect_backoff_min, Duration::from_secs(1));
    assert_eq!(config.log.format, LogFormat::Text);
}

#[test]
fn duplicate_ids_are_reported_for_every_kind() {
    let base = valid_base();
    let dup_station = format!("{base}\n[[station]]\nid = \"GARR\"\nsource = {{ tcp = \"h:1\" }}\n");
    assert_problem(
        &problems_of(&dup_station),
        &[
            "[[station]] #4 (id \"GARR\")",
            "duplicate station id \"GARR\" (first in #1)",
        ],
    );
    let dup_network = format!(
        "{base}\n[[network]]\nid = \"N1\"\nmaster = \"MATA\"\nauxiliaries = [\"GARR\", \"CREU\"]\n"
    );
    assert_problem(
        &problems_of(&dup_network),
        &["[[network]] #2", "duplicate network id \"N1\""],
    );
    let dup_mount = format!("{base}\n[[mount]]\nname = \"VRS\"\nkind = \"near\"\n");
    assert_problem(
        &problems_of(&dup_mount),
        &["[[mount]] #2", "duplicate mount name \"VRS\""],
    );
    let dup_user = format!(
        "{base}\n[[user]]\nname = \"fleet1\"\npassword_hash = \"{REFERENCE_ARGON2ID}\"\nmounts = []\n"
    );
    assert_problem(
        &problems_of(&dup_user),
        &["[[user]] #2", "duplicate user name \"fleet1\""],
    );
    let dup_upload = base.replace("upload = \"MATA\"", "upload = \"GARR\"");
    assert_problem(
        &problems_of(&dup_upload),
        &[
            "[[station]] #2",
            "source.upload",
            "duplicate upload mount \"GARR\"",
        ],
    );
}

#[test]
fn network_needs_known_stations_and_two_auxiliaries_besides_its_master() {
    let base = valid_base();
    let one_aux = base.replace(
        "auxiliaries = [\"MATA\", \"CREU\"]",
        "auxiliaries = [\"MATA\"]",
    );
    assert_problem(
        &problems_of(&one_aux),
        &["[[network]] #1", "at least 2 auxiliaries, found 1"],
    );
    let master_aux = base.replace(
        "auxiliaries = [\"MATA\", \"CREU\"]",
        "auxiliaries = [\"MATA\", \"CREU\", \"GARR\"]",
    );
    assert_problem(
        &problems_of(&master_aux),
        &[
            "auxiliaries[2]",
            "master \"GARR\" is also listed as an auxiliary",
        ],
    );
    let unknown_master = base.replace("master = \"GARR\"", "master = \"BELL\"");
    assert_problem(
        &problems_of(&unknown_master),
        &["master", "unknown station \"BELL\""],
    );
    let twice = base.replace(
        "auxiliaries = [\"MATA\", \"CREU\"]",
        "auxiliaries = [\"MATA\", \"MATA\"]",
    );
    let p = problems_of(&twice);
    assert_problem(&p, &["auxiliaries[1]", "\"MATA\" is listed twice"]);
    assert_problem(&p, &["at least 2 auxiliaries, found 1"]);
    let missing = base.replace("master = \"GARR\"\n", "");
    assert_problem(
        &problems_of(&missing),
        &["[[network]] #1", "master: is required"],
    );
}

#[test]
fn mounts_are_checked_by_kind() {
    let base = valid_base();
    let station_ok =
        format!("{base}\n[[mount]]\nname = \"GARR0\"\nkind = \"station\"\nstation = \"GARR\"\n");
    let config = parse_with(&station_ok, UPLOAD_ENV).expect("valid");
    assert_eq!(
        config.mounts["GARR0"].kind,
        MountKind::Station {
            station: "GARR".to_string()
        }
    );
    let no_station = format!("{base}\n[[mount]]\nname = \"GARR0\"\nkind = \"station\"\n");
    assert_problem(
        &problems_of(&no_station),
        &[
            "[[mount]] #2 (name \"GARR0\")",
            "station: is required for a mount of kind \"station\"",
        ],
    );
    let with_format = station_ok.replace(
        "station = \"GARR\"\n",
        "station = \"GARR\"\nformat = \"msm4\"\n",
    );
    assert_problem(
        &problems_of(&with_format),
        &["format", "does not apply to a mount of kind \"station\""],
    );
    let msm4 = base.replace(
        "kind = \"vrs\"",
        "kind = \"vrs\"\nformat = \"msm4\"\nnetworks = [\"N1\"]",
    );
    assert_eq!(
        parse_with(&msm4, UPLOAD_ENV).expect("valid").mounts["VRS"].kind,
        MountKind::Vrs {
            format: MsmFormat::Msm4,
            networks: vec!["N1".to_string()],
            snap_m: 0.0,
            switch_margin_m: 5000.0,
            dwell: Duration::from_secs(60),
            arp_interval: Duration::from_secs(10),
        }
    );
    let near = base.replace("kind = \"vrs\"", "kind = \"near\"\nformat = \"MSM7\"");
    assert_problem(
        &problems_of(&near),
        &["format", "\"MSM7\" is not one of \"msm7\", \"msm4\""],
    );
    let unknown_net = base.replace("kind = \"vrs\"", "kind = \"vrs\"\nnetworks = [\"N2\"]");
    assert_problem(
        &problems_of(&unknown_net),
        &["networks[0]", "unknown network \"N2\""],
    );
    let bad_kind = base.replace("kind = \"vrs\"", "kind = \"relay\"");
    assert_problem(
        &problems_of(&bad_kind),
        &["kind", "\"relay\" is not one of"],
    );
    let no_networks =
        "[[station]]\nid = \"A\"\nsource = { tcp = \"h:1\" }\n[[mount]]\nname = \"V\"\nkind = \"vrs\"\n";
    assert_problem(
        &problems_of(no_networks),
        &["[[mount]] #1", "needs at least one [[network]]"],
    );
}

#[test]
fn near_mount_takes_format_hysteresis_and_dwell_time() {
    let base = valid_base();
    let near = base.replace(
        "kind = \"vrs\"",
        "kind = \"near\"\nformat = \"msm4\"\nhysteresis_m = 500.0\ndwell_s = 5.0",
    );
    assert_eq!(
        parse_with(&near, UPLOAD_ENV).expect("valid").mounts["VRS"].kind,
        MountKind::Near {
            format: MsmFormat::Msm4,
            hysteresis_m: 500.0,
            dwell: Duration::from_secs(5),
        }
    );
    let default = base.replace("kind = \"vrs\"", "kind = \"near\"");
    assert_eq!(
        parse_with(&default, UPLOAD_ENV).expect("valid").mounts["VRS"].kind,
        MountKind::Near {
            format: MsmFormat::Msm7,
            hysteresis_m: 2000.0,
            dwell: Duration::from_secs(30),
        }
    );
    let negative = base.replace("kind = \"vrs\"", "kind = \"near\"\ndwell_s = -1.0");
    assert_problem(&problems_of(&negative), &["dwell_s", "-1"]);
    // A vrs mount has its own dwell time (network handover).
    let on_vrs = base.replace("kind = \"vrs\"", "kind = \"vrs\"\ndwell_s = 5.0");
    match parse_with(&on_vrs, UPLOAD_ENV).expect("valid").mounts["VRS"].kind {
        MountKind::Vrs { dwell, .. } => assert_eq!(dwell, Duration::from_secs(5)),
        ref other => panic!("{other:?}"),
    }
    let on_near = base.replace("kind = \"vrs\"", "kind = \"near\"\nswitch_margin_m = 5.0");
    assert_problem(
        &problems_of(&on_near),
        &[
            "switch_margin_m",
            "does not apply to a mount of kind \"near\"",
        ],
    );
}

#[test]
fn users_need_existing_mounts_and_an_argon2id_hash() {
    let base = valid_base();
    let config = parse_with(&base, UPLOAD_ENV).expect("valid");
    let hash = &config.users["fleet1"].password_hash;
    assert!(
        hash.verify(REFERENCE_PASSWORD.as_bytes()),
        "reference hash must verify"
    );
    assert!(!hash.verify(b"correct horse battery stapl"));

    let unknown = base.replace("mounts = [\"VRS\"]", "mounts = [\"VRS\", \"GARR0\"]");
    assert_problem(
        &problems_of(&unknown),
        &[
            "[[user]] #1 (name \"fleet1\")",
            "mounts[1]",
            "unknown mount \"GARR0\"",
        ],
    );
    let argon2i = base.replace(REFERENCE_ARGON2ID, REFERENCE_ARGON2I);
    assert_problem(
        &problems_of(&argon2i),
        &["password_hash", "hash algorithm is \"argon2i\""],
    );
    for bad in [
        "hunter2",
        "$argon2id$v=19$m=19456,t=2,p=1$",
        "$argon2id$v=19$m=1,t=2,p=1$Y25ydGstdGVzdC1zYWx0IQ$Xqcu4rS800Fc08iVP6Ze6i9Ynooyjj57Ay1DYpiRNWs",
    ] {
        let text = base.replace(REFERENCE_ARGON2ID, bad);
        let p = problems_of(&text);
        assert_problem(&p, &["[[user]] #1", "password_hash", "not an argon2id PHC string"]);
        // A mistyped plain password in password_hash must not be echoed.
        assert!(!p.join("\n").contains("hunter2"), "{p:?}");
    }
    let no_hash = base.replace(&format!("password_hash = \"{REFERENCE_ARGON2ID}\"\n"), "");
    assert_problem(&problems_of(&no_hash), &["password_hash: is required"]);
}

#[test]
fn password_env_must_be_set_and_not_empty() {
    let base = valid_base();
    let p = problems(&base, &[]);
    assert_eq!(p.len(), 3, "{p:?}");
    for (i, id) in ["GARR", "MATA", "CREU"].iter().enumerate() {
        assert_problem(
            &p,
            &[
                &format!("[[station]] #{} (id \"{id}\")", i + 1),
                "source.password_env: environment variable UPLOAD_PW is not set",
            ],
        );
    }
    let p = problems(&base, &[("UPLOAD_PW", "")]);
    assert_eq!(p.len(), 3);
    assert!(p
        .iter()
        .all(|l| l.contains("environment variable UPLOAD_PW is empty")));
    let bad_name = base.replace(
        "password_env = \"UPLOAD_PW\" }\n\n[[station]]\nid = \"MATA\"",
        "password_env = \"UPLOAD PW\" }\n\n[[station]]\nid = \"MATA\"",
    );
    assert_problem(
        &problems_of(&bad_name),
        &["\"UPLOAD PW\" is not an environment variable name"],
    );
}

fn station_with(source: &str) -> String {
    valid_base().replace(
        "source = { upload = \"CREU\", password_env = \"UPLOAD_PW\" }",
        &format!("source = {source}"),
    )
}

#[test]
fn ntrip_source_gga_needs_the_station_position_and_applies_to_ntrip_only() {
    let gga = "{ ntrip = \"ntrip://h/M\", gga = true }";
    let placed = station_with(gga).replace(
        "id = \"CREU\"\n",
        "id = \"CREU\"\nposition_ecef_m = [4715420.3054, 273177.8809, 4271946.7957]\n",
    );
    match &parse_with(&placed, UPLOAD_ENV).expect("valid").stations["CREU"].source {
        Source::Ntrip(n) => assert_eq!(n.gga_interval, Some(Duration::from_secs(10))),
        other => panic!("{other:?}"),
    }
    let every_2s = placed.replace("gga = true", "gga = true, gga_interval_s = 2.0");
    match &parse_with(&every_2s, UPLOAD_ENV).expect("valid").stations["CREU"].source {
        Source::Ntrip(n) => assert_eq!(n.gga_interval, Some(Duration::from_secs(2))),
        other => panic!("{other:?}"),
    }
    let off = station_with("{ ntrip = \"ntrip://h/M\" }");
    match &parse_with(&off, UPLOAD_ENV).expect("valid").stations["CREU"].source {
        Source::Ntrip(n) => assert_eq!(n.gga_interval, None),
        other => panic!("{other:?}"),
    }
    assert_problem(
        &problems_of(&station_with(gga)),
        &["source.gga", "set `position_ecef_m`"],
    );
    assert_problem(
        &problems_of(&station_with(
            "{ ntrip = \"ntrip://h/M\", gga_interval_s = 5.0 }",
        )),
        &["source.gga_interval_s", "without `gga = true`"],
    );
    assert_problem(
        &problems_of(&placed.replace("gga = true", "gga = true, gga_interval_s = 0.1")),
        &["source.gga_interval_s", "0.1"],
    );
    assert_problem(
        &problems_of(&station_with("{ tcp = \"h:1\", gga = true }")),
        &["source.gga", "does not apply to a tcp source"],
    );
}

#[test]
fn ntrip_source_url_is_parsed_with_version_and_default_port() {
    let text = station_with(
        "{ ntrip = \"ntrip://cnrtk@caster.example.org/CREU0\", password_env = \"UPLOAD_PW\", version = 2 }",
    );
    let config = parse_with(&text, UPLOAD_ENV).expect("valid");
    match &config.stations["CREU"].source {
        Source::Ntrip(n) => {
            assert_eq!(n.host, "caster.example.org");
            assert_eq!(n.port, NTRIP_DEFAULT_PORT);
            assert_eq!(n.port, 2101);
            assert_eq!(n.mount, "CREU0");
            assert_eq!(n.user.as_deref(), Some("cnrtk"));
            assert_eq!(n.version, NtripVersion::V2);
            assert_eq!(
                n.password.as_ref().map(Secret::expose),
                Some("upload-secret-value")
            );
        }
        other => panic!("{other:?}"),
    }
    let text = station_with("{ ntrip = \"ntrip://10.0.0.1:2102/M\" }");
    match &parse_with(&text, UPLOAD_ENV).expect("valid").stations["CREU"].source {
        Source::Ntrip(n) => {
            assert_eq!(
                (n.port, n.version, n.user.clone(), n.password.clone()),
                (2102, NtripVersion::V1, None, None)
            );
        }
        other => panic!("{other:?}"),
    }
    for (source, fragment) in [
        ("{ ntrip = \"http://h/M\" }", "the scheme must be ntrip://"),
        (
            "{ ntrip = \"ntrip://h:99999/M\" }",
            "the port is not a number",
        ),
        ("{ ntrip = \"ntrip://h\" }", "the /MOUNT is missing"),
        (
            "{ ntrip = \"ntrip://h/M\", version = 0 }",
            "0 is not one of 1, 2",
        ),
        (
            "{ ntrip = \"ntrip://h/M\", loop = true }",
            "source.loop: does not apply to an ntrip source",
        ),
        (
            "{ ntrip = \"ntrip://h/M\", password_hash = \"x\" }",
            "source.password_hash: does not apply to an ntrip source",
        ),
    ] {
        assert_problem(
            &problems_of(&station_with(source)),
            &["[[station]] #3 (id \"CREU\")", fragment],
        );
    }
}

#[test]
fn other_sources_are_parsed_and_checked() {
    let tcp = station_with("{ tcp = \"[2001:db8::1]:5017\" }");
    assert_eq!(
        parse_with(&tcp, UPLOAD_ENV).expect("valid").stations["CREU"].source,
        Source::Tcp(TcpSource {
            host: "2001:db8::1".to_string(),
            port: 5017
        })
    );
    let file = station_with("{ file = \"rec/CREU.rtcm3\", rate_hz = 10, loop = true }");
    assert_eq!(
        parse_with(&file, UPLOAD_ENV).expect("valid").stations["CREU"].source,
        Source::File(FileSource {
            path: "/etc/cnrtk/rec/CREU.rtcm3".into(),
            rate_hz: 10.0,
            looped: true
        })
    );
    let hashed = station_with(&format!(
        "{{ upload = \"CREU\", password_hash = \"{REFERENCE_ARGON2ID}\" }}"
    ));
    match &parse_with(&hashed, UPLOAD_ENV).expect("valid").stations["CREU"].source {
        Source::Upload(u) => {
            assert!(u.auth.verify(REFERENCE_PASSWORD.as_bytes()));
            assert!(!u.auth.verify(b"wrong"));
        }
        other => panic!("{other:?}"),
    }
    for (source, fragment) in [
        (
            "{ password_env = \"UPLOAD_PW\" }",
            "exactly one of `ntrip`, `upload`, `tcp`, `file` is required, found none",
        ),
        ("{ tcp = \"h:1\", file = \"f\" }", "found `tcp` and `file`"),
        (
            "{ upload = \"CREU\" }",
            "an upload source needs `password_env` or `password_hash`",
        ),
        (
            "{ upload = \"CREU\", password_env = \"UPLOAD_PW\", password_hash = \"x\" }",
            "give only one of `password_env` and `password_hash`",
        ),
        (
            "{ upload = \"CR EU\", password_env = \"UPLOAD_PW\" }",
            "source.upload: \"CR EU\" is not a valid name",
        ),
        ("{ tcp = \"h\" }", "the :port is missing"),
        (
            "{ tcp = \"h:1\", version = 2 }",
            "source.version: does not apply to a tcp source",
        ),
        (
            "{ file = \"f\", rate_hz = 0 }",
            "source.rate_hz: 0 is outside",
        ),
        ("{ file = \"\" }", "source.file: must not be empty"),
    ] {
        assert_problem(
            &problems_of(&station_with(source)),
            &["[[station]] #3 (id \"CREU\")", fragment],
        );
    }
    let no_source = valid_base().replace(
        "source = { upload = \"CREU\", password_env = \"UPLOAD_PW\" }\n",
        "",
    );
    assert_problem(
        &problems_of(&no_source),
        &["[[station]] #3", "source: is required"],
    );
}

#[test]
fn station_position_must_be_on_the_earth_surface() {
    let with_pos = |pos: &str| {
        valid_base().replace(
            "position_ecef_m = [4796983.5767, 160309.1177, 4187340.3773]",
            &format!("position_ecef_m = {pos}"),
        )
    };
    // The Hong Kong station HKSC (southern/eastern hemisphere signs) is fine.
    parse_with(
        &with_pos("[-2414266.9197, 5386768.9868, 2407460.0314]"),
        UPLOAD_ENV,
    )
    .expect("valid");
    for (pos, fragment) in [
        ("[0.0, 0.0, 0.0]", "|r| = 0.0 m"),
        (
            "[4796983.5767, 160309.1177, 5187340.3773]",
            "not on the Earth's surface",
        ),
        (
            "[4796.9835767, 160.3091177, 4187.3403773]",
            "not on the Earth's surface",
        ),
        (
            "[4796983.5767, 160309.1177]",
            "must have 3 numbers, found 2",
        ),
    ] {
        assert_problem(
            &problems_of(&with_pos(pos)),
            &["[[station]] #1", "position_ecef_m", fragment],
        );
    }
    assert_problem(
        &problems_of(&with_pos("[\"4796983.5767\", 1.0, 2.0]")),
        &["[[station]] #1", "invalid type"],
    );
}

#[test]
fn limits_have_defaults_ranges_and_consistency_checks() {
    let config = parse_with(&valid_base(), UPLOAD_ENV).expect("valid");
    let l = &config.limits;
    assert!(l.max_connections_per_user <= l.max_connections);
    assert!(l.max_connections_per_address <= l.max_connections);
    assert!(l.reconnect_backoff_min <= l.reconnect_backoff_max);
    assert!(l.handshake_timeout > Duration::ZERO && l.stall_timeout > Duration::ZERO);

    let with = |limits: &str| format!("[limits]\n{limits}\n{}", valid_base());
    let config = parse_with(&with("handshake_timeout_s = 2.5\nmax_connections = 7\nmax_connections_per_user = 7\nmax_connections_per_address = 7"), UPLOAD_ENV)
        .expect("valid");
    assert_eq!(config.limits.handshake_timeout, Duration::from_millis(2500));
    assert_eq!(config.limits.max_connections, 7);
    for (limits, fragment) in [
        (
            "max_connections = 5\nmax_connections_per_user = 6",
            "max_connections_per_user: 6 must not exceed `max_connections` (5)",
        ),
        (
            "max_connections = 5\nmax_connections_per_address = 6",
            "max_connections_per_address: 6 must not exceed",
        ),
        ("stall_timeout_s = -1", "stall_timeout_s: -1 is outside"),
        ("gga_timeout_s = nan", "gga_timeout_s: NaN is outside"),
        ("rover_queue_bytes = 10", "rover_queue_bytes: 10 is outside"),
        ("rover_max_lag_s = \"10\"", "invalid type"),
    ] {
        assert_problem(&problems_of(&with(limits)), &["[limits]", fragment]);
    }
}

#[test]
fn engine_log_and_admin_values_are_checked() {
    let with = |section: &str| format!("{section}\n{}", valid_base());
    let config = parse_with(
        &with("[engine]\nleveling = \"off\"\ninterpolation = \"idw\"\nroot_network = \"N1\"\n[log]\nlevel = \"debug\"\nformat = \"json\""),
        UPLOAD_ENV,
    )
    .expect("valid");
    assert_eq!(config.engine.leveling, Leveling::Off);
    assert_eq!(config.engine.interpolation, Interpolation::Idw);
    assert_eq!(config.engine.root_network.as_deref(), Some("N1"));
    assert_eq!(
        config.log,
        Log {
            level: LogLevel::Debug,
            format: LogFormat::Json
        }
    );
    assert_problem(
        &problems_of(&with("[engine]\nroot_network = \"N7\"")),
        &["[engine]", "root_network: unknown network \"N7\""],
    );
    assert_problem(
        &problems_of(&with("[engine]\nelevation_mask_deg = 95")),
        &["[engine]", "elevation_mask_deg: 95 is outside 0 to 90"],
    );
    assert_problem(
        &problems_of(&with("[log]\nlevel = \"INFO\"")),
        &["[log]", "level: \"INFO\" is not one of"],
    );

    let config = parse_with(
        &with("[caster]\nadmin_listen = \"127.0.0.1:8080\"\n[admin]\ntoken_env = \"ADMIN_TOKEN\""),
        &[("UPLOAD_PW", "x"), ("ADMIN_TOKEN", "t0ken")],
    )
    .expect("valid");
    let admin = config.admin.expect("admin enabled");
    assert_eq!(admin.listen, "127.0.0.1:8080".parse().expect("addr"));
    assert_eq!(admin.token.as_ref().map(Secret::expose), Some("t0ken"));
    let config = parse_with(&with("[admin]\nlisten = \"[::1]:8081\""), UPLOAD_ENV).expect("valid");
    assert_eq!(
        config.admin.expect("admin").listen,
        "[::1]:8081".parse().expect("addr")
    );
    assert_problem(
        &problems_of(&with(
            "[caster]\nadmin_listen = \"127.0.0.1:8080\"\n[admin]\nlisten = \"127.0.0.1:8081\"",
        )),
        &[
            "[admin]",
            "give only one of `caster.admin_listen` and `admin.listen`",
        ],
    );
    assert_problem(
        &problems_of(&with("[caster]\nlisten = []")),
        &["[caster]", "listen: must not be empty"],
    );
    assert_problem(
        &problems_of(&with(
            "[caster]\nlisten = [\"127.0.0.1:2101\", \"127.0.0.1:2101\"]",
        )),
        &["[caster]", "listen[1]: \"127.0.0.1:2101\" is listed twice"],
    );
    assert_problem(
        &problems_of(&with("[caster]\nlisten = [\"caster.example.org:2101\"]")),
        &["listen[0]", "is not a socket address"],
    );
}

#[test]
fn sections_of_the_wrong_type_are_reported() {
    let text = format!("caster = 3\nlog = \"debug\"\n{}", valid_base());
    let p = problems_of(&text);
    assert_eq!(p.len(), 2, "{p:?}");
    assert_problem(&p, &["[caster], line 1", "must be a table, found integer"]);
    assert_problem(&p, &["[log], line 2", "must be a table, found string"]);
    let text = "[station]\nid = \"A\"\n";
    assert_problem(
        &problems_of(text),
        &["top level", "station", "must be an array of tables"],
    );
    let text = "station = [1, 2]\n";
    assert_problem(
        &problems_of(text),
        &["[[station]] #2", "must be a table, found integer"],
    );
}

#[test]
fn reload_diff_sees_changed_users_only() {
    let old = parse_with(&valid_base(), UPLOAD_ENV).expect("valid");
    let new_text = valid_base().replace("mounts = [\"VRS\"]", "mounts = []");
    let new = parse_with(&new_text, UPLOAD_ENV).expect("valid");
    assert_ne!(old, new);
    assert_eq!(old.stations, new.stations);
    assert_eq!(old.networks, new.networks);
    assert_eq!(old.mounts, new.mounts);
    assert_ne!(old.users["fleet1"], new.users["fleet1"]);
}
