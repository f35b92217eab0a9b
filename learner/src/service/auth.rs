//! The token check in front of the Learner service: `authorization: Bearer <token>` or
//! UNAUTHENTICATED (counted). Health and reflection are mounted outside it.

use std::sync::Arc;

use tonic::service::Interceptor;
use tonic::{Request, Status};

use super::reject::Rejection;
use super::state::Shared;

/// Checks the bearer token on every Learner call.
#[derive(Clone)]
pub struct TokenCheck {
    expected: Arc<[u8]>,
    shared: Arc<Shared>,
}

impl TokenCheck {
    /// A check for `token` that counts refusals in `shared`.
    pub fn new(token: &str, shared: Arc<Shared>) -> Self {
        Self {
            expected: format!("Bearer {token}").into_bytes().into(),
            shared,
        }
    }
}

/// Compares in time independent of where the inputs differ, so the token cannot be guessed
/// byte by byte from response times.
fn same_bytes(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

impl Interceptor for TokenCheck {
    fn call(&mut self, req: Request<()>) -> Result<Request<()>, Status> {
        match req.metadata().get("authorization") {
            Some(v) if same_bytes(v.as_bytes(), &self.expected) => Ok(req),
            Some(_) => Err(self.shared.refuse(Rejection::Unauthenticated(
                "wrong token: send `authorization: Bearer <token>` with the learner's token",
            ))),
            None => Err(self.shared.refuse(Rejection::Unauthenticated(
                "missing token: send `authorization: Bearer <token>` with the learner's token",
            ))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn comparison_needs_every_byte() {
        assert!(same_bytes(b"Bearer abc", b"Bearer abc"));
        assert!(!same_bytes(b"Bearer abd", b"Bearer abc"));
        assert!(!same_bytes(b"Bearer ab", b"Bearer abc"));
        assert!(!same_bytes(b"", b"x"));
    }
}
