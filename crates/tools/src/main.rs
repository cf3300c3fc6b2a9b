//! cnrtk: the toolbox command. Each subcommand lives in its own module of the
//! cnrtk-tools library; this file only dispatches.

use std::process::ExitCode;

const USAGE: &str = "usage: cnrtk <command> [options]

commands:
  spp --obs FILE --nav FILE                     single-point position per epoch (JSON lines)
  corrections --obs FILE --nav FILE [--pos X,Y,Z]
                                                Compact RTK corrections per epoch, satellite, signal
  dump FILE|-                                   one JSON object per RTCM 3 message
  passwd [--verify HASH]                        argon2id hash of the password on stdin (for password_hash)
  replay --scenario FILE (--upload HOST:PORT --password-env VAR | --serve ADDR)
         [--speed X] [--ntrip-version 1|2] [--loop] [--passes N] [--format msm7|msm4]
                                                play a scenario's stations as live NTRIP sources
  sim --layout korea70|metro2|FILE --seed N --out DIR [--start T] [--duration S] [--interval S]
      [--scenario-out FILE] [--nav FILE] [--mask DEG] [--slip-rate PER_H] [--gap-rate PER_H]
      [--systems G,E,C]                         simulated stations, users and vehicles with known truth
                                                (systems: default those with ephemerides in --nav)
      [--upload HOST:PORT --password-env VAR | --serve ADDR] [--ntrip-version 1|2] [--speed X]
      [--live-users]                            ... and stream the stations live while simulating
  eval rover --pos FILE.pos (--ref X,Y,Z | --ref-track TRACK.csv | --scenario FILE)
       [--from T] [--to T] [--skip-s S] [--out DIR]
                                                fix rate, 2DRMS, fix losses of an RTKLIB solution file
  eval table1|boundary|predicted --scenario FILE ...
                                                the paper's figures (DESIGN §6)";

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(cmd) = args.first() else {
        eprintln!("{USAGE}");
        return ExitCode::from(2);
    };
    let rest = &args[1..];
    let result = match cmd.as_str() {
        "spp" => cnrtk_tools::spp::run(rest),
        "corrections" => cnrtk_tools::corrections::run(rest),
        "dump" => cnrtk_tools::dump::run(rest),
        "passwd" => cnrtk_tools::passwd::run(rest),
        "replay" => cnrtk_tools::replay::run(rest),
        "sim" => cnrtk_tools::sim::run(rest),
        "eval" => cnrtk_tools::eval::run(rest),
        "-h" | "--help" | "help" => {
            println!("{USAGE}");
            Ok(())
        }
        other => {
            eprintln!("cnrtk: unknown command {other:?}\n\n{USAGE}");
            return ExitCode::from(2);
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("cnrtk {cmd}: {e:#}");
            ExitCode::FAILURE
        }
    }
}
