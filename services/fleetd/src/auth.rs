//! Bearer tokens and roles. A token is 256 random bits, printed once; only its
//! SHA-256 is stored, so the database never holds a usable credential.

use chrono::Utc;
use sha2::{Digest, Sha256};

use crate::db::{NewToken, Store, StoreResult};

/// Who is calling.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Principal {
    /// Reads fleet data, registers and retires bikes and riders, force-closes rentals.
    Operator,
    /// Acts only on their own rentals and profile.
    Rider(String),
    /// Acts only for itself.
    Bike(String),
}

/// A token's role.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// Operator.
    Operator,
    /// Rider.
    Rider,
    /// Bike.
    Bike,
}

impl Role {
    /// Storage name.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Operator => "operator",
            Self::Rider => "rider",
            Self::Bike => "bike",
        }
    }

    /// Parse.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "operator" => Some(Self::Operator),
            "rider" => Some(Self::Rider),
            "bike" => Some(Self::Bike),
            _ => None,
        }
    }
}

/// Hex SHA-256 of a token.
pub fn hash_token(token: &str) -> String {
    let d = Sha256::digest(token.as_bytes());
    d.iter().map(|b| format!("{b:02x}")).collect()
}

/// A fresh token: `sus_` and 64 hex digits (two v4 UUIDs: 244 random bits from the OS).
pub fn new_token() -> String {
    format!(
        "sus_{}{}",
        uuid::Uuid::new_v4().simple(),
        uuid::Uuid::new_v4().simple()
    )
}

/// A fresh identifier with a prefix (`bike_…`, `rnt_…`).
pub fn new_id(prefix: &str) -> String {
    format!("{prefix}_{}", uuid::Uuid::new_v4().simple())
}

/// A created token: its id (for revocation) and the secret (shown once).
#[derive(Debug, Clone)]
pub struct IssuedToken {
    /// Token id.
    pub id: String,
    /// The bearer secret.
    pub token: String,
}

/// A fresh token for `role` and its subject, `expires_in_s` real seconds from
/// now: the secret to show once, and the row (its hash) to store.
pub fn mint(
    role: Role,
    rider_id: Option<&str>,
    bike_id: Option<&str>,
    expires_in_s: Option<i64>,
) -> (IssuedToken, NewToken) {
    let token = new_token();
    let id = new_id("tok");
    let now = Utc::now().timestamp_millis();
    let row = NewToken {
        id: id.clone(),
        hash: hash_token(&token),
        role: role.as_str(),
        rider_id: rider_id.map(str::to_owned),
        bike_id: bike_id.map(str::to_owned),
        created_at: now,
        expires_at: expires_in_s.map(|s| now + s.saturating_mul(1000)),
    };
    (IssuedToken { id, token }, row)
}

/// Create and store a token for `role` and its subject; `expires_in` in real
/// seconds (`fleetd token create`, the tests' operators). Through the same
/// store call as `POST /v1/tokens`: a retired bike or rider gets none (409
/// `bike_retired` / `rider_retired`), where the CLI used to mint one that
/// worked, so a retired bike could report again.
pub async fn create_token(
    store: &Store,
    role: Role,
    rider_id: Option<&str>,
    bike_id: Option<&str>,
    expires_in_s: Option<i64>,
) -> StoreResult<IssuedToken> {
    let (issued, row) = mint(role, rider_id, bike_id, expires_in_s);
    store
        .create_token(&row, None, Utc::now().timestamp_millis())
        .await?;
    Ok(issued)
}

/// Why a token was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refused {
    /// No such token.
    Unknown,
    /// Revoked.
    Revoked,
    /// Expired.
    Expired,
}

/// Resolve a bearer token to its principal (expiry in real time).
pub async fn authenticate(store: &Store, token: &str) -> StoreResult<Result<Principal, Refused>> {
    let Some(row) = store.find_token(&hash_token(token)).await? else {
        return Ok(Err(Refused::Unknown));
    };
    if row.revoked_at.is_some() {
        return Ok(Err(Refused::Revoked));
    }
    if row
        .expires_at
        .is_some_and(|e| e <= Utc::now().timestamp_millis())
    {
        return Ok(Err(Refused::Expired));
    }
    Ok(match (Role::parse(&row.role), row.rider_id, row.bike_id) {
        (Some(Role::Operator), _, _) => Ok(Principal::Operator),
        (Some(Role::Rider), Some(r), _) => Ok(Principal::Rider(r)),
        (Some(Role::Bike), _, Some(b)) => Ok(Principal::Bike(b)),
        _ => Err(Refused::Unknown),
    })
}

/// Parse a duration like `30d`, `12h`, `15m`, `90s` or plain seconds.
pub fn parse_duration_s(s: &str) -> Option<i64> {
    let s = s.trim();
    let (num, mult) = match s.chars().last()? {
        'd' => (&s[..s.len() - 1], 86_400),
        'h' => (&s[..s.len() - 1], 3_600),
        'm' => (&s[..s.len() - 1], 60),
        's' => (&s[..s.len() - 1], 1),
        _ => (s, 1),
    };
    let n: i64 = num.parse().ok()?;
    (n > 0).then(|| n.saturating_mul(mult))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_are_random_and_hashed() {
        let a = new_token();
        assert_ne!(a, new_token());
        assert_eq!(a.len(), 4 + 64);
        assert_eq!(hash_token(&a).len(), 64);
        assert_ne!(hash_token(&a), a);
    }

    #[test]
    fn durations_parse() {
        assert_eq!(parse_duration_s("30d"), Some(30 * 86_400));
        assert_eq!(parse_duration_s("90"), Some(90));
        assert_eq!(parse_duration_s("0d"), None);
        assert_eq!(parse_duration_s("x"), None);
    }
}
