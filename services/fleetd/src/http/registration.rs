//! What `POST /v1/bikes` and `POST /v1/riders` share: the first token and
//! the replay of a registration retried with the same `Idempotency-Key`
//! (`db/registrations.rs` says what a replay does and why).

use crate::AppState;
use crate::auth::{IssuedToken, Role, mint};
use crate::db::{Registration, RegistrationKind, StoreError};

use super::error::ApiResult;

/// The first token of a new `kind` subject `id`: the secret and the row.
pub fn first_token(kind: RegistrationKind, id: &str) -> (IssuedToken, crate::db::NewToken) {
    match kind {
        RegistrationKind::Bike => mint(Role::Bike, None, Some(id), None),
        RegistrationKind::Rider => mint(Role::Rider, Some(id), None, None),
    }
}

/// The registration `key` names, for `request_json` (None without a key).
pub fn under_key<'a>(key: Option<&'a str>, request_json: &'a str) -> Option<Registration<'a>> {
    key.map(|key| Registration { key, request_json })
}

/// The registration made under `reg.key`, replayed with a fresh token: the
/// subject's id and the token. None: no registration has this key.
pub async fn replay(
    s: &AppState,
    kind: RegistrationKind,
    reg: &Registration<'_>,
) -> ApiResult<Option<(String, IssuedToken)>> {
    Ok(s.store
        .replay_registration(kind, reg, s.now_ms(), |subject| first_token(kind, subject))
        .await?)
}

/// After a refused insert: the replay of the registration that a concurrent
/// try with the same key committed first (it took the id or the key), if
/// that is what happened. Otherwise the refusal stands.
pub async fn replay_after(
    s: &AppState,
    kind: RegistrationKind,
    reg: Option<&Registration<'_>>,
    refused: StoreError,
) -> ApiResult<(String, IssuedToken)> {
    let duplicate = matches!(
        refused,
        StoreError::Conflict("bikes_pkey" | "riders_pkey" | "registrations_pkey")
    );
    if let (true, Some(reg)) = (duplicate, reg) {
        if let Some(found) = replay(s, kind, reg).await? {
            return Ok(found);
        }
    }
    Err(refused.into())
}
