//! The wire API of the mutual-distillation depth service: the code generated from `mdd/v1/*.proto`, the
//! bearer-token interceptors, TLS settings, the f16 codec and the check of exchanged predictions, and the
//! conversions between wire messages and domain types.

pub mod auth;
pub mod codec;
pub mod conversions;
pub mod pb;
pub mod prediction;
pub mod tls;
