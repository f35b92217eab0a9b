//! `stride status`: asks a learner for its training status and prints it as a table or JSON.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use clap::Args;
use stride_proto::pb;
use stride_proto::pb::learner_client::LearnerClient;
use tokio_util::sync::CancellationToken;
use tonic::metadata::MetadataValue;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint};
use tonic::{Request, Status};

use crate::service_cli::TokenArgs;

/// Options of `stride status`.
#[derive(Args, Clone, Debug)]
pub struct StatusArgs {
    /// The learner's URL, e.g. http://127.0.0.1:50051.
    #[arg(long)]
    pub learner: String,
    #[command(flatten)]
    pub token: TokenArgs,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Keep printing an update every --interval milliseconds until interrupted (ctrl-c or
    /// SIGTERM, exit status 0), the learner stops, or --count updates are printed.
    #[arg(long)]
    pub watch: bool,
    /// Milliseconds between updates with --watch.
    #[arg(long, default_value_t = 1000)]
    pub interval: u32,
    /// With --watch, stop after printing this many updates.
    #[arg(long, requires = "watch", value_parser = clap::value_parser!(u64).range(1..))]
    pub count: Option<u64>,
    /// PEM CA certificate that signed the learner's TLS certificate; use it with an https://
    /// URL, whose host (a name such as localhost, or an IP address) the certificate must be
    /// valid for.
    #[arg(long)]
    pub ca_cert: Option<PathBuf>,
}

/// Adds the token to a request.
type AttachToken = Box<dyn FnMut(Request<()>) -> Result<Request<()>, Status> + Send>;

/// A status client: the learner's gRPC client with the token attached to every call.
pub type Client =
    LearnerClient<tonic::service::interceptor::InterceptedService<Channel, AttachToken>>;

/// Connects to `url` (with a 5 s connect timeout) and returns a client that sends `token`.
pub async fn connect(url: &str, token: &str, ca_cert: Option<&PathBuf>) -> anyhow::Result<Client> {
    let mut endpoint = Endpoint::from_shared(url.to_owned())
        .with_context(|| format!("invalid learner URL {url:?}"))?
        .connect_timeout(Duration::from_secs(5))
        .timeout(Duration::from_secs(10));
    if let Some(path) = ca_cert {
        let pem = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        endpoint = endpoint
            .tls_config(ClientTlsConfig::new().ca_certificate(Certificate::from_pem(pem)))
            .context("configuring TLS")?;
    }
    let channel = endpoint
        .connect()
        .await
        .with_context(|| format!("cannot reach the learner at {url}"))?;
    let value: MetadataValue<_> = format!("Bearer {token}")
        .parse()
        .context("the token is not a valid header value")?;
    let attach: AttachToken = Box::new(move |mut request: Request<()>| {
        request
            .metadata_mut()
            .insert("authorization", value.clone());
        Ok(request)
    });
    Ok(LearnerClient::with_interceptor(channel, attach))
}

/// Prints the status once, or keeps printing it with `--watch` until `shutdown` is
/// cancelled, the stream ends or `--count` updates are printed.
pub async fn run(args: &StatusArgs, shutdown: CancellationToken) -> anyhow::Result<()> {
    let mut client = connect(&args.learner, &args.token.resolve()?, args.ca_cert.as_ref()).await?;
    if !args.watch {
        let status = client
            .get_status(pb::StatusRequest {})
            .await
            .context("GetStatus failed")?
            .into_inner();
        print(&status, args.json)?;
        return Ok(());
    }
    let mut stream = client
        .watch_status(pb::WatchStatusRequest {
            interval_ms: args.interval,
        })
        .await
        .context("WatchStatus failed")?
        .into_inner();
    let mut printed = 0u64;
    while args.count.is_none_or(|count| printed < count) {
        tokio::select! {
            _ = shutdown.cancelled() => return Ok(()),
            next = stream.message() => match next.context("status stream failed")? {
                Some(status) => print(&status, args.json)?,
                None => return Ok(()),
            },
        }
        printed += 1;
    }
    Ok(())
}

fn print(status: &pb::TrainingStatus, json: bool) -> anyhow::Result<()> {
    if json {
        println!(
            "{}",
            serde_json::to_string(status).context("encoding JSON")?
        );
    } else {
        println!("{}", table(status));
    }
    Ok(())
}

/// The status as a readable table.
pub fn table(s: &pb::TrainingStatus) -> String {
    let mut out = String::new();
    let line = |out: &mut String, k: &str, v: String| out.push_str(&format!("{k:<22} {v}\n"));
    line(&mut out, "env", s.env_id.clone());
    line(
        &mut out,
        "env steps",
        format!(
            "{} / {}{}",
            s.env_steps,
            s.total_steps,
            if s.finished { " (finished)" } else { "" }
        ),
    );
    line(&mut out, "policy version", s.policy_version.to_string());
    line(&mut out, "updates", s.updates.to_string());
    line(&mut out, "steps/s", format!("{:.0}", s.steps_per_second));
    line(&mut out, "uptime", format!("{:.0} s", s.uptime_seconds));
    if let Some(e) = &s.episodes {
        line(
            &mut out,
            "episodes (last 100)",
            format!(
                "{} of {}: return mean {:.1} min {:.1} max {:.1}, length {:.0}",
                e.count, e.total, e.mean_return, e.min_return, e.max_return, e.mean_length
            ),
        );
    }
    if let Some(u) = &s.last_update {
        line(
            &mut out,
            "last update",
            format!(
                "policy {:.4} value {:.4} entropy {:.3} kl {:.4} clipfrac {:.3} ev {:.3} ({:.1} s)",
                u.policy_loss,
                u.value_loss,
                u.entropy,
                u.approx_kl,
                u.clipfrac,
                u.explained_variance,
                u.seconds
            ),
        );
    }
    if let Some(r) = &s.rejections {
        line(
            &mut out,
            "rejected",
            format!(
                "shape {} non-finite {} unknown-actor {} future-version {} sequence {} oversized {} rate-limited {} unauthenticated {} other {}",
                r.bad_shape,
                r.non_finite,
                r.unknown_actor,
                r.future_version,
                r.bad_sequence,
                r.oversized,
                r.rate_limited,
                r.unauthenticated,
                r.other
            ),
        );
    }
    if let Some(l) = &s.policy_lag {
        line(
            &mut out,
            "policy lag",
            format!("{:?} (dropped {})", l.counts, l.dropped),
        );
    }
    out.push_str(&format!(
        "\n{:>5} {:<24} {:<22} {:>5} {:>10} {:>8} {:>6} {:>4} {:>6} {:>8} {:>8} {:>8} {:>8} {:>9}\n",
        "id",
        "name",
        "peer",
        "envs",
        "steps",
        "steps/s",
        "seen",
        "lag",
        "share",
        "idle",
        "accepted",
        "dropped",
        "diverged",
        "connected"
    ));
    for a in &s.actors {
        out.push_str(&format!(
            "{:>5} {:<24} {:<22} {:>5} {:>10} {:>8.0} {:>5.1}s {:>4} {:>5.1}% {:>7.1}s {:>8} {:>8} {:>8} {:>9}\n",
            a.actor_id,
            a.name,
            a.peer,
            a.num_envs,
            a.env_steps,
            a.steps_per_second,
            a.seconds_since_seen,
            a.last_lag,
            100.0 * a.batch_share,
            a.idle_seconds,
            a.fragments_accepted,
            a.fragments_dropped,
            a.fragments_diverged,
            if a.connected { "yes" } else { "no" }
        ));
    }
    out
}
