//! Visitor tokens an operator mints for a kiosk: short-lived, single-use and signed.
//!
//! A token is `mt1.<expiry>.<nonce>.<mac>`: the expiry in milliseconds of this server's clock
//! since it started, a random nonce, and an HMAC-SHA256 over the session, the expiry and the
//! nonce under a key drawn when the server starts. So a token names no session in clear, works
//! only for the session it was minted for, cannot be forged or extended, and dies with the
//! process (it is short-lived by design). Redeeming one records its nonce until it expires, so
//! it admits one hello.

use std::collections::HashMap;
use std::sync::{Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

use hmac::{Hmac, Mac};
use sha2::Sha256;

/// The longest a minted token may live.
pub const MAX_TTL: Duration = Duration::from_secs(24 * 3600);
/// How long a minted token lives unless the operator says otherwise.
pub const DEFAULT_TTL: Duration = Duration::from_secs(15 * 60);

const PREFIX: &str = "mt1";

/// Why a token was not accepted. The client hears only `unauthorized`; the reason is logged.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TokenError {
    #[error("not a minted token")]
    Malformed,
    #[error("the signature does not match this session")]
    BadSignature,
    #[error("the token expired")]
    Expired,
    #[error("the token was already used")]
    Used,
}

/// A freshly minted token.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Minted {
    pub token: String,
    /// How long it stays valid from now.
    pub expires_in: Duration,
}

/// The server's minted tokens: the signing key, and the nonces already redeemed.
pub struct Tokens {
    key: [u8; 32],
    /// Expiries count from here.
    epoch: Instant,
    /// Redeemed nonces and when each stops mattering (its token's expiry).
    used: Mutex<HashMap<u64, Instant>>,
}

impl std::fmt::Debug for Tokens {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Never the key.
        f.debug_struct("Tokens")
            .field("epoch", &self.epoch)
            .field("redeemed", &self.used().len())
            .finish_non_exhaustive()
    }
}

impl Tokens {
    /// Tokens signed with a key drawn from the operating system's randomness (through `rand`'s
    /// thread generator, a CSPRNG), expiries counted from `epoch`.
    pub fn new(epoch: Instant) -> Self {
        Self::with_key(rand::random(), epoch)
    }

    /// Tokens signed with `key` (tests).
    pub fn with_key(key: [u8; 32], epoch: Instant) -> Self {
        Self {
            key,
            epoch,
            used: Mutex::new(HashMap::new()),
        }
    }

    /// A token for `session` valid from `now` for `ttl` (at most [`MAX_TTL`]).
    pub fn mint(&self, session: &str, ttl: Duration, now: Instant) -> Minted {
        let ttl = ttl.min(MAX_TTL);
        let expiry = self.millis(now + ttl);
        let nonce: u64 = rand::random();
        let mac = self.mac(session, expiry, nonce);
        Minted {
            token: format!("{PREFIX}.{expiry}.{nonce:016x}.{}", hex(&mac)),
            expires_in: ttl,
        }
    }

    /// Whether `token` looks like a minted token (so a session's static tokens are tried
    /// first and a minted one's failure can be told apart).
    pub fn is_minted(token: &str) -> bool {
        token.starts_with("mt1.")
    }

    /// Accepts `token` for `session` once, if it is signed for it and not expired.
    ///
    /// # Errors
    /// Why not; a failed attempt uses nothing up.
    pub fn redeem(&self, session: &str, token: &str, now: Instant) -> Result<(), TokenError> {
        let mut parts = token.split('.');
        let (Some(PREFIX), Some(expiry), Some(nonce), Some(mac), None) = (
            parts.next(),
            parts.next(),
            parts.next(),
            parts.next(),
            parts.next(),
        ) else {
            return Err(TokenError::Malformed);
        };
        let expiry: u64 = expiry.parse().map_err(|_| TokenError::Malformed)?;
        let nonce = u64::from_str_radix(nonce, 16).map_err(|_| TokenError::Malformed)?;
        let mac = unhex(mac).ok_or(TokenError::Malformed)?;
        self.hmac(session, expiry, nonce)
            .verify_slice(&mac)
            .map_err(|_| TokenError::BadSignature)?;
        let expires_at = self.epoch + Duration::from_millis(expiry);
        if now >= expires_at {
            return Err(TokenError::Expired);
        }
        let mut used = self.used();
        used.retain(|_, until| *until > now);
        if used.insert(nonce, expires_at).is_some() {
            return Err(TokenError::Used);
        }
        Ok(())
    }

    fn millis(&self, at: Instant) -> u64 {
        u64::try_from(at.saturating_duration_since(self.epoch).as_millis()).unwrap_or(u64::MAX)
    }

    fn hmac(&self, session: &str, expiry: u64, nonce: u64) -> Hmac<Sha256> {
        // A key of any length is valid for HMAC.
        let mut mac = <Hmac<Sha256> as Mac>::new_from_slice(&self.key)
            .unwrap_or_else(|_| unreachable!("HMAC takes keys of any length"));
        mac.update(PREFIX.as_bytes());
        mac.update(&(session.len() as u64).to_le_bytes());
        mac.update(session.as_bytes());
        mac.update(&expiry.to_le_bytes());
        mac.update(&nonce.to_le_bytes());
        mac
    }

    fn mac(&self, session: &str, expiry: u64, nonce: u64) -> Vec<u8> {
        self.hmac(session, expiry, nonce)
            .finalize()
            .into_bytes()
            .to_vec()
    }

    /// A poisoned lock only means a thread panicked holding it; the set is still whole.
    fn used(&self) -> MutexGuard<'_, HashMap<u64, Instant>> {
        self.used.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn unhex(text: &str) -> Option<Vec<u8>> {
    if !text.len().is_multiple_of(2) || !text.is_ascii() {
        return None;
    }
    (0..text.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&text[i..i + 2], 16).ok())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::Clock;

    fn tokens() -> (Tokens, Instant) {
        let t0 = crate::clock::ManualClock::new().now();
        (Tokens::with_key([7; 32], t0), t0)
    }

    #[test]
    fn a_minted_token_admits_once() {
        let (tokens, t0) = tokens();
        let minted = tokens.mint("kiosk", Duration::from_secs(60), t0);
        assert!(Tokens::is_minted(&minted.token));
        assert_eq!(minted.expires_in, Duration::from_secs(60));
        assert_eq!(tokens.redeem("kiosk", &minted.token, t0), Ok(()));
        assert_eq!(
            tokens.redeem("kiosk", &minted.token, t0),
            Err(TokenError::Used)
        );
    }

    #[test]
    fn a_token_is_refused_after_its_expiry_for_another_session_or_altered() {
        let (tokens, t0) = tokens();
        let minted = tokens.mint("kiosk", Duration::from_secs(60), t0);
        let late = t0 + Duration::from_secs(60);
        assert_eq!(
            tokens.redeem("kiosk", &minted.token, late),
            Err(TokenError::Expired)
        );
        assert_eq!(
            tokens.redeem("other", &minted.token, t0),
            Err(TokenError::BadSignature)
        );
        // A later expiry written into the token breaks its signature.
        let mut parts: Vec<&str> = minted.token.split('.').collect();
        let extended = (parts[1].parse::<u64>().expect("expiry") + 1_000_000).to_string();
        parts[1] = &extended;
        assert_eq!(
            tokens.redeem("kiosk", &parts.join("."), t0),
            Err(TokenError::BadSignature)
        );
        // Another server's key signs other tokens.
        let other = Tokens::with_key([8; 32], t0);
        assert_eq!(
            other.redeem("kiosk", &minted.token, t0),
            Err(TokenError::BadSignature)
        );
        // Failed attempts used nothing up.
        assert_eq!(tokens.redeem("kiosk", &minted.token, t0), Ok(()));
    }

    #[test]
    fn garbage_is_malformed_and_ttls_are_capped() {
        let (tokens, t0) = tokens();
        for bad in [
            "",
            "s3cret",
            "mt1",
            "mt1.x.y.z",
            "mt1.1.2.3.4",
            "mt1.5.0f.zz",
            "mt1.5.0f.abc",
        ] {
            assert_eq!(
                tokens.redeem("kiosk", bad, t0),
                Err(TokenError::Malformed),
                "{bad}"
            );
        }
        let long = tokens.mint("kiosk", Duration::from_secs(10 * 24 * 3600), t0);
        assert_eq!(long.expires_in, MAX_TTL);
    }

    #[test]
    fn redeemed_nonces_are_forgotten_once_their_tokens_expire() {
        let (tokens, t0) = tokens();
        for _ in 0..10 {
            let minted = tokens.mint("kiosk", Duration::from_secs(1), t0);
            tokens.redeem("kiosk", &minted.token, t0).expect("fresh");
        }
        assert_eq!(tokens.used().len(), 10);
        let later = t0 + Duration::from_secs(2);
        let minted = tokens.mint("kiosk", Duration::from_secs(1), later);
        tokens.redeem("kiosk", &minted.token, later).expect("fresh");
        assert_eq!(tokens.used().len(), 1, "the expired ones are pruned");
    }
}
