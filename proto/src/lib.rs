//! The wire API of the mutual-distillation depth service: the code generated from `mdd/v1/*.proto`, the
//! bearer-token interceptors, TLS settings, and the conversions between wire messages and domain types.

pub mod auth;
pub mod pb;
pub mod tls;
