//! The coordinator's side of the bearer token: every gRPC call (jobs, workers, reflection) must carry it.
//! A refusal answers `Unauthenticated` and is logged with the caller's address and the reason, never the
//! presented value.

use mdd_api::auth::{check, Token};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use tonic::{Request, Status};

/// The server-side check, as a tonic interceptor. `None` = authentication switched off (`--no-auth`).
#[derive(Clone)]
pub struct RequireToken {
    token: Option<Token>,
    refused: Arc<AtomicU64>,
}

impl RequireToken {
    pub fn new(token: Option<Token>) -> RequireToken {
        RequireToken {
            token,
            refused: Arc::new(AtomicU64::new(0)),
        }
    }

    /// Requests refused so far.
    pub fn refused(&self) -> u64 {
        self.refused.load(Ordering::Relaxed)
    }

    pub fn enabled(&self) -> bool {
        self.token.is_some()
    }
}

impl tonic::service::Interceptor for RequireToken {
    fn call(&mut self, req: Request<()>) -> Result<Request<()>, Status> {
        let Some(token) = &self.token else {
            return Ok(req);
        };
        match check(token, &req) {
            Ok(()) => Ok(req),
            Err(why) => {
                self.refused.fetch_add(1, Ordering::Relaxed);
                let peer = req
                    .remote_addr()
                    .map(|a| a.to_string())
                    .unwrap_or_else(|| "unknown".into());
                tracing::warn!(%peer, reason = why.as_str(), "refused an unauthenticated gRPC call");
                Err(Status::unauthenticated(format!(
                    "{}: give the service token (MDD_TOKEN or MDD_TOKEN_FILE)",
                    why.as_str()
                )))
            }
        }
    }
}
