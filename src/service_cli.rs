//! What the service commands share: the shared token, and shutdown on ctrl-c or SIGTERM.

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Args;
use tokio_util::sync::CancellationToken;

/// Where the shared token comes from: `--token`, `STRIDE_TOKEN`, or `--token-file`.
#[derive(Args, Clone, Debug, Default)]
pub struct TokenArgs {
    /// Shared secret every RPC must carry (except health checks). Prefer STRIDE_TOKEN or
    /// --token-file: command lines are visible to other users of the machine.
    #[arg(long, env = "STRIDE_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// File holding the shared token (surrounding whitespace is ignored).
    #[arg(long, conflicts_with = "token")]
    pub token_file: Option<PathBuf>,
}

impl TokenArgs {
    /// The token, or an error that says how to provide one.
    pub fn resolve(&self) -> anyhow::Result<String> {
        let token = match (&self.token, &self.token_file) {
            (Some(t), _) => t.trim().to_owned(),
            (None, Some(path)) => std::fs::read_to_string(path)
                .with_context(|| format!("reading the token file {}", path.display()))?
                .trim()
                .to_owned(),
            (None, None) => {
                bail!("a shared token is required: pass --token-file FILE or set STRIDE_TOKEN")
            }
        };
        if token.is_empty() {
            bail!("the shared token is empty");
        }
        Ok(token)
    }
}

/// A token cancelled on the first ctrl-c or SIGTERM.
pub fn shutdown_on_signals() -> anyhow::Result<CancellationToken> {
    let token = CancellationToken::new();
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .context("installing the SIGTERM handler")?;
    let cancel = token.clone();
    tokio::spawn(async move {
        tokio::select! {
            _ = tokio::signal::ctrl_c() => tracing::info!("ctrl-c: shutting down"),
            _ = term.recv() => tracing::info!("SIGTERM: shutting down"),
        }
        cancel.cancel();
    });
    Ok(token)
}
