//! The coordinator's side of the bearer token: every gRPC call of the job and worker services and of
//! reflection must carry it (the health service answers without it). A refusal answers `Unauthenticated` and
//! is counted and logged in aggregate ([`Refusals`]) with the caller's address and the reason, never the
//! presented value.

use crate::state::refusals::{Reason, Refusals};
use mdd_api::auth::{check, Token};
use std::sync::Arc;
use std::time::Instant;
use tonic::{Request, Status};

/// The server-side check, as a tonic interceptor. `None` = authentication switched off (`--no-auth`).
#[derive(Clone)]
pub struct RequireToken {
    token: Option<Token>,
    refusals: Arc<Refusals>,
}

impl RequireToken {
    pub fn new(token: Option<Token>) -> RequireToken {
        RequireToken {
            token,
            refusals: Arc::new(Refusals::default()),
        }
    }

    /// Count and log refusals in `refusals` (the coordinator's, exported in `/metrics`).
    pub fn with_refusals(mut self, refusals: Arc<Refusals>) -> RequireToken {
        self.refusals = refusals;
        self
    }

    /// Requests refused so far.
    pub fn refused(&self) -> u64 {
        self.refusals.count(Reason::Unauthenticated)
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
                let peer = req.remote_addr().map(|a| a.ip());
                self.refusals
                    .refuse(Reason::Unauthenticated, why.as_str(), peer, Instant::now());
                Err(Status::unauthenticated(format!(
                    "{}: give the service token (MDD_TOKEN or MDD_TOKEN_FILE)",
                    why.as_str()
                )))
            }
        }
    }
}
