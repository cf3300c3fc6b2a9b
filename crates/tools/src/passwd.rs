//! `cnrtk passwd`: turns a password read from stdin into an argon2id hash in
//! PHC string format (RFC 9106 Argon2id, version 0x13, with the argon2
//! crate's default cost m = 19456 KiB, t = 2, p = 1 and a 16-byte random salt
//! from the operating system) for the caster configuration's
//! `password_hash`; `--verify HASH` checks a password against such a hash.

use std::io::BufRead;

use anyhow::{bail, Result};
use argon2::password_hash::rand_core::OsRng;
use argon2::password_hash::{PasswordHash, PasswordHasher, PasswordVerifier, SaltString};
use argon2::Argon2;

use crate::args::Args;

/// The PHC algorithm identifier the caster accepts.
pub const ARGON2ID: &str = "argon2id";

/// Why a password could not be hashed or checked.
#[derive(Debug, thiserror::Error)]
pub enum PasswdError {
    #[error("cannot read the password from stdin: {0}")]
    Read(#[from] std::io::Error),
    #[error("the password is empty")]
    Empty,
    #[error("not a PHC password hash: {reason}")]
    BadHash { reason: String },
    #[error("hash algorithm is {algorithm:?}, expected \"argon2id\"")]
    NotArgon2id { algorithm: String },
    #[error("hashing failed: {reason}")]
    Hash { reason: String },
}

/// Reads one line (the password without its line ending); refuses an empty
/// one.
pub fn read_password(mut input: impl BufRead) -> Result<String, PasswdError> {
    let mut line = String::new();
    input.read_line(&mut line)?;
    let password = line
        .strip_suffix('\n')
        .map(|l| l.strip_suffix('\r').unwrap_or(l))
        .unwrap_or(&line);
    if password.is_empty() {
        return Err(PasswdError::Empty);
    }
    Ok(password.to_string())
}

/// An argon2id PHC string for `password`, with a fresh random salt.
pub fn hash_password(password: &str) -> Result<String, PasswdError> {
    if password.is_empty() {
        return Err(PasswdError::Empty);
    }
    let salt = SaltString::generate(&mut OsRng);
    Argon2::default()
        .hash_password(password.as_bytes(), &salt)
        .map(|h| h.to_string())
        .map_err(|e| PasswdError::Hash {
            reason: e.to_string(),
        })
}

/// Whether `password` matches the argon2id PHC string `hash`.
pub fn verify_password(password: &str, hash: &str) -> Result<bool, PasswdError> {
    let parsed = PasswordHash::new(hash).map_err(|e| PasswdError::BadHash {
        reason: e.to_string(),
    })?;
    if parsed.algorithm.as_str() != ARGON2ID {
        return Err(PasswdError::NotArgon2id {
            algorithm: parsed.algorithm.as_str().to_string(),
        });
    }
    match Argon2::default().verify_password(password.as_bytes(), &parsed) {
        Ok(()) => Ok(true),
        Err(argon2::password_hash::Error::Password) => Ok(false),
        Err(e) => Err(PasswdError::BadHash {
            reason: e.to_string(),
        }),
    }
}

/// The options this command takes (each `--NAME VALUE`); `cnrtk help`
/// names every one (tested).
pub const OPTIONS: &[&str] = &["verify"];
/// Its switches (`--NAME`, no value).
pub const SWITCHES: &[&str] = &[];

/// `cnrtk passwd [--verify HASH]`: prints the hash of the password on stdin;
/// with `--verify`, succeeds only if the password matches `HASH`.
pub fn run(args: &[String]) -> Result<()> {
    let args = Args::parse(args, OPTIONS, SWITCHES)?;
    if let Some(extra) = args.positional().first() {
        bail!("unexpected argument {extra:?} (the password is read from stdin)");
    }
    let stdin = std::io::stdin();
    if std::io::IsTerminal::is_terminal(&stdin) {
        eprint!("password (echoed; pipe it in to hide it): ");
    }
    let password = read_password(stdin.lock())?;
    match args.optional("verify") {
        Some(hash) => {
            if verify_password(&password, hash)? {
                eprintln!("password matches");
                Ok(())
            } else {
                bail!("password does not match");
            }
        }
        None => {
            println!("{}", hash_password(&password)?);
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_one_line_without_its_ending() {
        assert_eq!(
            read_password("s3cret pw\r\nnext".as_bytes()).expect("a line"),
            "s3cret pw"
        );
        assert_eq!(read_password("last".as_bytes()).expect("a line"), "last");
        assert!(matches!(
            read_password("\n".as_bytes()),
            Err(PasswdError::Empty)
        ));
        assert!(matches!(
            read_password("".as_bytes()),
            Err(PasswdError::Empty)
        ));
    }
}
