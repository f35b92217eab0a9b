//! Follows the learner's weight stream: reassembles chunks into policy bundles, decodes and
//! checks them, and publishes each newer version for the stepping thread.

use std::sync::Arc;

use stride_common::env::{EnvId, Variation};
use stride_common::policy::PolicyBundle;
use stride_proto::convert::WeightsAssembler;
use stride_proto::pb;
use tokio::sync::watch;
use tracing::{debug, info, warn};

use crate::error::ActorError;
use crate::stepper::{PolicyUpdate, check_policy};

/// Decodes a reassembled bundle of `version` and checks that it fits `env`; its episodes are
/// to start with `variation`.
pub fn decode_bundle(
    version: u64,
    bytes: &[u8],
    env: EnvId,
    variation: Variation,
) -> Result<PolicyUpdate, ActorError> {
    let bundle = PolicyBundle::from_bytes(bytes)
        .map_err(|e| ActorError::BadWeights(format!("version {version}: {e}")))?;
    if bundle.version != version {
        // The chunk header is what the learner counts lag against; keep to it.
        warn!(
            version,
            bundle_version = bundle.version,
            "bundle's own version differs from its chunks'; using the chunks'"
        );
    }
    check_policy(&bundle, env)?;
    Ok(PolicyUpdate {
        version,
        bundle: Arc::new(bundle),
        variation,
    })
}

/// Reads chunks until the stream fails or ends (both an error: the weight stream should last
/// as long as the registration) and publishes every complete version newer than the last.
pub(crate) async fn follow(
    mut stream: tonic::Streaming<pb::WeightsChunk>,
    policy: watch::Sender<Option<PolicyUpdate>>,
    env: EnvId,
) -> ActorError {
    let mut assembler = WeightsAssembler::default();
    loop {
        let chunk = match stream.message().await {
            Ok(Some(chunk)) => chunk,
            Ok(None) => return ActorError::StreamEnded("SubscribeWeights"),
            Err(status) => return ActorError::rpc("SubscribeWeights", status),
        };
        let whole = match assembler.push(chunk) {
            Ok(Some(done)) => done,
            Ok(None) => continue,
            Err(e) => return ActorError::BadWeights(e.to_string()),
        };
        let version = whole.version;
        let newest = policy.borrow().as_ref().map(|p| p.version);
        if newest.is_some_and(|v| version <= v) {
            debug!(version, "ignoring a version that is not newer");
            continue;
        }
        match decode_bundle(version, &whole.bytes, env, whole.variation) {
            Ok(update) => {
                info!(version, bytes = whole.bytes.len(), "received policy");
                policy.send_replace(Some(update));
            }
            Err(e) => return e,
        }
    }
}
