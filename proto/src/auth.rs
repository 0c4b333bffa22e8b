//! The service's shared bearer token: where every process reads it (`MDD_TOKEN`, or the file `MDD_TOKEN_FILE`
//! names; never a command-line argument, which `ps` shows to everyone), the client side that puts it on each
//! gRPC call, and the constant-time check the coordinator makes.

use sha2::{Digest, Sha256};
use std::fmt;
use std::path::{Path, PathBuf};
use tonic::metadata::MetadataValue;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;
use tonic::{Request, Status};

/// Environment variable holding the token itself.
pub const TOKEN_ENV: &str = "MDD_TOKEN";
/// Environment variable naming a file that holds the token (a Kubernetes or compose secret).
pub const TOKEN_FILE_ENV: &str = "MDD_TOKEN_FILE";
/// Shortest token accepted: guessing must not be practical.
pub const MIN_TOKEN_LEN: usize = 16;
const MAX_TOKEN_LEN: usize = 4096;

/// A shared secret. Its `Debug` and `Display` never show the value.
#[derive(Clone, PartialEq, Eq)]
pub struct Token(String);

impl fmt::Debug for Token {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Token(<{} bytes, hidden>)", self.0.len())
    }
}

#[derive(Debug, thiserror::Error)]
pub enum TokenError {
    #[error("{TOKEN_FILE_ENV}={path}: cannot read the token file: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("the token from {origin} is {len} characters; use at least {MIN_TOKEN_LEN} (e.g. `openssl rand -hex 32`)")]
    TooShort { origin: String, len: usize },
    #[error("the token from {origin} is longer than {MAX_TOKEN_LEN} characters")]
    TooLong { origin: String },
    #[error("the token from {origin} holds characters that cannot go in an HTTP header (use printable ASCII)")]
    NotPrintable { origin: String },
    #[error("both {TOKEN_ENV} and {TOKEN_FILE_ENV} are set; set one")]
    Both,
}

impl Token {
    /// A token from text (surrounding whitespace, such as a file's final newline, is dropped).
    pub fn new(text: &str, origin: &str) -> Result<Token, TokenError> {
        let t = text.trim();
        if t.len() > MAX_TOKEN_LEN {
            return Err(TokenError::TooLong {
                origin: origin.into(),
            });
        }
        if !t.bytes().all(|b| (0x21..0x7f).contains(&b)) {
            return Err(TokenError::NotPrintable {
                origin: origin.into(),
            });
        }
        if t.len() < MIN_TOKEN_LEN {
            return Err(TokenError::TooShort {
                origin: origin.into(),
                len: t.len(),
            });
        }
        Ok(Token(t.to_string()))
    }

    /// A fresh random token (for `coordinator demo`, which starts its own workers).
    pub fn random() -> Token {
        use rand::RngCore;
        let mut bytes = [0u8; 24];
        rand::rngs::OsRng.fill_bytes(&mut bytes);
        Token(hex::encode(bytes))
    }

    pub fn from_file(path: &Path) -> Result<Token, TokenError> {
        let text = std::fs::read_to_string(path).map_err(|source| TokenError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Token::new(&text, &format!("{TOKEN_FILE_ENV}={}", path.display()))
    }

    /// The token from the environment: `MDD_TOKEN`, or the file `MDD_TOKEN_FILE` names; `None` when neither
    /// is set.
    pub fn from_env() -> Result<Option<Token>, TokenError> {
        let direct = std::env::var(TOKEN_ENV).ok().filter(|s| !s.is_empty());
        let file = std::env::var_os(TOKEN_FILE_ENV).filter(|s| !s.is_empty());
        match (direct, file) {
            (Some(_), Some(_)) => Err(TokenError::Both),
            (Some(t), None) => Token::new(&t, TOKEN_ENV).map(Some),
            (None, Some(p)) => Token::from_file(Path::new(&p)).map(Some),
            (None, None) => Ok(None),
        }
    }

    /// The value of the token, for handing it to a child process's environment.
    pub fn expose(&self) -> &str {
        &self.0
    }

    /// Whether `presented` is this token, in time independent of where they differ.
    pub fn matches(&self, presented: &str) -> bool {
        let a = Sha256::digest(self.0.as_bytes());
        let b = Sha256::digest(presented.as_bytes());
        a.iter()
            .zip(b.iter())
            .fold(0u8, |acc, (x, y)| acc | (x ^ y))
            == 0
    }

    /// The `authorization` header value of a request that carries this token.
    fn header(&self) -> MetadataValue<tonic::metadata::Ascii> {
        format!("Bearer {}", self.0)
            .parse()
            .expect("tokens are printable ASCII (checked in Token::new)")
    }
}

/// Why a request was refused, without the token's value.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    Missing,
    Malformed,
    Wrong,
}

impl Refusal {
    pub fn as_str(self) -> &'static str {
        match self {
            Refusal::Missing => "no authorization header",
            Refusal::Malformed => "authorization header is not `Bearer <token>`",
            Refusal::Wrong => "wrong token",
        }
    }
}

/// Check a request's `authorization` metadata against `token`.
pub fn check<T>(token: &Token, req: &Request<T>) -> Result<(), Refusal> {
    let Some(v) = req.metadata().get("authorization") else {
        return Err(Refusal::Missing);
    };
    let v = v.to_str().map_err(|_| Refusal::Malformed)?;
    let presented = v
        .strip_prefix("Bearer ")
        .or_else(|| v.strip_prefix("bearer "))
        .ok_or(Refusal::Malformed)?;
    if token.matches(presented.trim()) {
        Ok(())
    } else {
        Err(Refusal::Wrong)
    }
}

/// The client side: adds `authorization: Bearer <token>` to every call (nothing when there is no token).
#[derive(Clone, Debug, Default)]
pub struct BearerAuth(Option<Token>);

impl BearerAuth {
    pub fn new(token: Option<Token>) -> BearerAuth {
        BearerAuth(token)
    }
}

impl tonic::service::Interceptor for BearerAuth {
    fn call(&mut self, mut req: Request<()>) -> Result<Request<()>, Status> {
        if let Some(t) = &self.0 {
            req.metadata_mut().insert("authorization", t.header());
        }
        Ok(req)
    }
}

/// A channel whose calls carry the token.
pub type AuthChannel = InterceptedService<Channel, BearerAuth>;

pub fn with_token(channel: Channel, token: Option<Token>) -> AuthChannel {
    InterceptedService::new(channel, BearerAuth::new(token))
}

#[cfg(test)]
mod tests {
    use super::*;
    use tonic::service::Interceptor;

    const T: &str = "0123456789abcdef0123";

    #[test]
    fn tokens_are_trimmed_and_checked_for_length_and_characters() {
        assert_eq!(Token::new(&format!("  {T}\n"), "x").unwrap().expose(), T);
        assert!(matches!(
            Token::new("short", "x"),
            Err(TokenError::TooShort { len: 5, .. })
        ));
        assert!(matches!(
            Token::new("0123456789 abcdef0123", "x"),
            Err(TokenError::NotPrintable { .. })
        ));
        assert!(matches!(
            Token::new(&"a".repeat(5000), "x"),
            Err(TokenError::TooLong { .. })
        ));
        assert_ne!(Token::random(), Token::random());
        assert!(Token::random().expose().len() >= MIN_TOKEN_LEN);
    }

    #[test]
    fn debug_never_shows_the_value() {
        let t = Token::new(T, "x").unwrap();
        assert!(!format!("{t:?}").contains(T));
        let e = Token::new("tiny-secret", "MDD_TOKEN")
            .unwrap_err()
            .to_string();
        assert!(!e.contains("tiny-secret"), "{e}");
    }

    #[test]
    fn the_client_side_header_passes_the_check_and_others_do_not() {
        let t = Token::new(T, "x").unwrap();
        let req = BearerAuth::new(Some(t.clone()))
            .call(Request::new(()))
            .unwrap();
        assert_eq!(check(&t, &req), Ok(()));

        let none = BearerAuth::new(None).call(Request::new(())).unwrap();
        assert_eq!(check(&t, &none), Err(Refusal::Missing));

        let other = Token::new("another-token-of-enough-length", "x").unwrap();
        let req = BearerAuth::new(Some(other)).call(Request::new(())).unwrap();
        assert_eq!(check(&t, &req), Err(Refusal::Wrong));

        let mut req = Request::new(());
        req.metadata_mut()
            .insert("authorization", format!("Basic {T}").parse().unwrap());
        assert_eq!(check(&t, &req), Err(Refusal::Malformed));
    }

    #[test]
    fn a_token_file_is_read_and_a_missing_one_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("token");
        std::fs::write(&p, format!("{T}\n")).unwrap();
        assert_eq!(Token::from_file(&p).unwrap().expose(), T);
        let missing = dir.path().join("nope");
        let e = Token::from_file(&missing).unwrap_err().to_string();
        assert!(e.contains("nope") && e.contains(TOKEN_FILE_ENV), "{e}");
    }
}
