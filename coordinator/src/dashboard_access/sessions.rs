//! The dashboard's login sessions: random ids handed out as a cookie after a login, kept in memory (hashed)
//! with an expiry, bounded in number. A restarted coordinator forgets them: its users log in again.

use sha2::{Digest, Sha256};
use std::collections::HashMap;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// How long a login lasts.
pub const SESSION_TTL: Duration = Duration::from_secs(12 * 3600);
/// Most sessions held at once; past it the one closest to expiry is dropped.
pub const MAX_SESSIONS: usize = 1024;
/// Longest cookie value looked up (ids are 48 hex digits).
const MAX_ID_LEN: usize = 128;

/// Live sessions by the SHA-256 of their id (a lookup's timing says nothing about the ids), with their
/// expiry.
pub struct Sessions {
    live: Mutex<HashMap<[u8; 32], Instant>>,
    ttl: Duration,
    cap: usize,
}

impl Default for Sessions {
    fn default() -> Self {
        Sessions::new(SESSION_TTL, MAX_SESSIONS)
    }
}

fn key(id: &str) -> [u8; 32] {
    Sha256::digest(id.as_bytes()).into()
}

impl Sessions {
    pub fn new(ttl: Duration, cap: usize) -> Sessions {
        Sessions {
            live: Mutex::new(HashMap::new()),
            ttl,
            cap: cap.max(1),
        }
    }

    fn live(&self) -> std::sync::MutexGuard<'_, HashMap<[u8; 32], Instant>> {
        // A panic elsewhere leaves the map consistent (every operation is a single insert or remove).
        self.live.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// A new session: its id, for the cookie.
    pub fn create(&self, now: Instant) -> String {
        let id = mdd_api::auth::Token::random().expose().to_string();
        let mut live = self.live();
        if live.len() >= self.cap {
            live.retain(|_, expiry| *expiry > now);
        }
        if live.len() >= self.cap {
            if let Some(oldest) = live.iter().min_by_key(|(_, e)| **e).map(|(k, _)| *k) {
                live.remove(&oldest);
            }
        }
        live.insert(key(&id), now + self.ttl);
        id
    }

    /// Whether `id` is a session that has not expired.
    pub fn is_valid(&self, id: &str, now: Instant) -> bool {
        if id.is_empty() || id.len() > MAX_ID_LEN {
            return false;
        }
        let k = key(id);
        let mut live = self.live();
        match live.get(&k) {
            Some(expiry) if *expiry > now => true,
            Some(_) => {
                live.remove(&k);
                false
            }
            None => false,
        }
    }

    /// Ends a session (logout).
    pub fn end(&self, id: &str) {
        if id.len() <= MAX_ID_LEN {
            self.live().remove(&key(id));
        }
    }

    pub fn len(&self) -> usize {
        self.live().len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sessions_are_valid_until_they_expire_or_end() {
        let s = Sessions::new(Duration::from_secs(10), 8);
        let t0 = Instant::now();
        let id = s.create(t0);
        assert_eq!(id.len(), 48);
        assert!(s.is_valid(&id, t0 + Duration::from_secs(9)));
        assert!(!s.is_valid(&id, t0 + Duration::from_secs(10)));
        // Expired sessions are forgotten when looked up.
        assert!(s.is_empty());
        let id = s.create(t0);
        assert!(!s.is_valid("not-a-session", t0));
        assert!(!s.is_valid("", t0));
        assert!(!s.is_valid(&"a".repeat(1000), t0));
        s.end(&id);
        assert!(!s.is_valid(&id, t0));
    }

    #[test]
    fn the_number_of_sessions_is_bounded() {
        let s = Sessions::new(Duration::from_secs(100), 3);
        let t0 = Instant::now();
        let first = s.create(t0);
        let ids: Vec<String> = (1..=5)
            .map(|i| s.create(t0 + Duration::from_secs(i)))
            .collect();
        assert_eq!(s.len(), 3);
        // The oldest go first; the newest stay.
        assert!(!s.is_valid(&first, t0));
        assert!(ids[2..].iter().all(|id| s.is_valid(id, t0)));
    }
}
