//! What `POST /v1/bikes`, `POST /v1/riders` and `POST /v1/tokens` share: the
//! first token and the replay of a registration retried with the same
//! `Idempotency-Key` (`db/registrations.rs` says what a replay does and why).

use std::future::Future;

use axum::http::StatusCode;

use crate::AppState;
use crate::auth::IssuedToken;
use crate::db::{NewToken, Registration, RegistrationKind, StoreError};

use super::error::ApiResult;

/// A registration from request to answer, the same for bikes, riders and
/// tokens: with a key, the replay of an earlier one under it; otherwise
/// `create` stores the subject `id` with the token `mint(id)` made (one
/// transaction), and a refusal that a concurrent try with the same key
/// explains is answered with that try's replay. Returns the status (201 new,
/// 200 replayed) and the subject's id with the token to answer.
pub async fn register<Fut>(
    s: &AppState,
    kind: RegistrationKind,
    reg: Option<&Registration<'_>>,
    id: String,
    mint: impl Fn(&str) -> (IssuedToken, NewToken),
    create: impl FnOnce(NewToken) -> Fut,
) -> ApiResult<(StatusCode, (String, IssuedToken))>
where
    Fut: Future<Output = Result<(), StoreError>>,
{
    if let Some(reg) = reg {
        if let Some(found) = replay(s, kind, reg, &mint).await? {
            return Ok((StatusCode::OK, found));
        }
    }
    let (tok, row) = mint(&id);
    match create(row).await {
        Ok(()) => Ok((StatusCode::CREATED, (id, tok))),
        Err(e) => Ok((StatusCode::OK, replay_after(s, kind, reg, e, &mint).await?)),
    }
}

/// The registration `key` names, for `request_json` (None without a key).
pub fn under_key<'a>(key: Option<&'a str>, request_json: &'a str) -> Option<Registration<'a>> {
    key.map(|key| Registration { key, request_json })
}

/// The registration made under `reg.key`, replayed with the fresh token
/// `mint` makes for the subject's id: that id and the token. None: no
/// registration has this key.
async fn replay(
    s: &AppState,
    kind: RegistrationKind,
    reg: &Registration<'_>,
    mint: impl FnOnce(&str) -> (IssuedToken, NewToken),
) -> ApiResult<Option<(String, IssuedToken)>> {
    Ok(s.store
        .replay_registration(kind, reg, s.now_ms(), mint)
        .await?)
}

/// After a refused insert: the replay of the registration that a concurrent
/// try with the same key committed first (it took the id or the key), if
/// that is what happened. Otherwise the refusal stands.
async fn replay_after(
    s: &AppState,
    kind: RegistrationKind,
    reg: Option<&Registration<'_>>,
    refused: StoreError,
    mint: impl FnOnce(&str) -> (IssuedToken, NewToken),
) -> ApiResult<(String, IssuedToken)> {
    let duplicate = matches!(
        refused,
        StoreError::Conflict("bikes_pkey" | "riders_pkey" | "registrations_pkey")
    );
    if let (true, Some(reg)) = (duplicate, reg) {
        if let Some(found) = replay(s, kind, reg, mint).await? {
            return Ok(found);
        }
    }
    Err(refused.into())
}
