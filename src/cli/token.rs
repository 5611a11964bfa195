//! `graspd token`: a new bearer token for `security.tokens_file`. The token is
//! printed once, on stdout; only its hash is stored, so a leaked token file
//! lets nobody call the server.

use std::io::Write;
use std::path::PathBuf;

use clap::Args;

use crate::error::{Error, Result};
use crate::security::auth::{new_token, token_hash_hex, TokenTable};
use crate::security::Scopes;

#[derive(Args, Debug, Clone)]
pub struct TokenArgs {
    /// Who holds it (a robot cell, a person): logs and rate limits use it.
    #[arg(long)]
    pub name: String,
    /// detect, admin or detect+admin.
    #[arg(long, default_value = "detect")]
    pub scope: String,
    /// Append the line to this token file (created with mode 0600) instead of
    /// printing it on stderr; the server picks it up on its next reload.
    #[arg(long)]
    pub append: Option<PathBuf>,
}

pub fn run(a: TokenArgs) -> Result<()> {
    let scopes = Scopes::parse(&a.scope).map_err(Error::InvalidInput)?;
    if a.name.is_empty()
        || a.name
            .chars()
            .any(|c| c.is_whitespace() || c == '#' || c == ';')
    {
        return Err(Error::invalid(
            "--name must be non-empty, without spaces, '#' or ';'",
        ));
    }
    let token = new_token()?;
    let line = format!("{} {} {}", a.name, scopes, token_hash_hex(&token));
    match &a.append {
        None => eprintln!("add this line to the token file:\n{line}"),
        Some(path) => {
            let old = std::fs::read_to_string(path).unwrap_or_default();
            // Refuses a duplicate name (or a broken file) before writing anything.
            TokenTable::parse(&format!("{old}\n{line}"), &path.display().to_string())?;
            let mut opts = std::fs::OpenOptions::new();
            opts.create(true).append(true);
            #[cfg(unix)]
            std::os::unix::fs::OpenOptionsExt::mode(&mut opts, 0o600);
            let mut f = opts.open(path).map_err(|e| Error::io(path, e))?;
            let sep = if old.is_empty() || old.ends_with('\n') {
                ""
            } else {
                "\n"
            };
            writeln!(f, "{sep}{line}").map_err(|e| Error::io(path, e))?;
            eprintln!("appended '{}' ({scopes}) to {}", a.name, path.display());
        }
    }
    println!("{token}");
    Ok(())
}
