//! cnrtk: the toolbox command. Each subcommand lives in its own module of the
//! cnrtk-tools library; this file only dispatches.

use std::process::ExitCode;

const USAGE: &str = "usage: cnrtk <command> [options]

commands:
  spp --obs FILE --nav FILE[,FILE..] [--mask DEG] [--systems GREC] [--start T] [--end T]
      [--no-iono] [--no-tropo] [--sats]         single-point position per epoch (JSON lines)
  corrections --obs FILE --nav FILE [--pos X,Y,Z] [--mask DEG] [--systems GREC] [--start T] [--end T]
                                                Compact RTK corrections per epoch, satellite, signal
  dump [--date YYYY-MM-DD] [--epochs] [--stats] FILE|-
                                                one JSON object per RTCM 3 message (or epoch)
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
  eval table1 --scenario FILE [--truth FILE] [--leveling master|off]
       [--start T] [--end T] [--duration-s S] [--out DIR]
  eval boundary --scenario FILE [--path LAT,LON:LAT,LON] [--networks N1,N2] [--points N]
       [--leveling master|off] [--interpolation linear|idw]
       [--start T] [--end T] [--duration-s S] [--out DIR]
  eval predicted --scenario FILE [--networks N1,N2] [--leveling master|off] [--mask-deg DEG]
       [--skip-s S] [--start T] [--end T] [--duration-s S] [--out DIR]
                                                the paper's figures (DESIGN §6)
times T: YYYY-MM-DDTHH:MM:SS (GPST)";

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

#[cfg(test)]
mod tests {
    use super::USAGE;
    use cnrtk_tools::{corrections, dump, eval, passwd, replay, sim, spp};

    /// The lines of one command in the usage text: its first line and the
    /// indented lines after it, up to the next command.
    fn block(command: &str) -> String {
        let head = format!("  {command} ");
        let mut lines = USAGE.lines().skip_while(|l| !l.starts_with(&head));
        let first = lines.next().unwrap_or_default();
        let rest: Vec<&str> = lines.take_while(|l| l.starts_with("   ")).collect();
        format!("{first}\n{}", rest.join("\n"))
    }

    #[test]
    fn help_names_every_option_of_every_command() {
        let commands: [(&str, &[&str], &[&str]); 10] = [
            ("spp", spp::OPTIONS, spp::SWITCHES),
            ("corrections", corrections::OPTIONS, corrections::SWITCHES),
            ("dump", dump::OPTIONS, dump::SWITCHES),
            ("passwd", passwd::OPTIONS, passwd::SWITCHES),
            ("replay", replay::OPTIONS, replay::SWITCHES),
            ("sim", sim::OPTIONS, sim::SWITCHES),
            ("eval rover", eval::rover::OPTIONS, eval::rover::SWITCHES),
            ("eval table1", eval::table1::OPTIONS, eval::table1::SWITCHES),
            (
                "eval boundary",
                eval::boundary::OPTIONS,
                eval::boundary::SWITCHES,
            ),
            (
                "eval predicted",
                eval::predicted::OPTIONS,
                eval::predicted::SWITCHES,
            ),
        ];
        let mut missing = Vec::new();
        for (command, options, switches) in commands {
            let text = block(command);
            assert!(text.len() > command.len() + 2, "no usage for {command}");
            for name in options.iter().chain(switches) {
                let flag = format!("--{name}");
                let named = text
                    .split(|c: char| !(c.is_ascii_alphanumeric() || c == '-'))
                    .any(|w| w == flag);
                if !named {
                    missing.push(format!("{command} {flag}"));
                }
            }
        }
        assert!(missing.is_empty(), "not in `cnrtk help`: {missing:?}");
    }
}
