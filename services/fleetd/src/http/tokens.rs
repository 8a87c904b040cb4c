//! Tokens: operators issue and revoke credentials for riders, bikes and other operators.

use axum::Router;
use axum::extract::State;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Json as AxumJson};
use axum::routing::{delete, post};
use serde::{Deserialize, Serialize};
use serde_json::json;

use super::error::{ApiError, ApiResult, Code};
use super::extract::{Allowed, IdempotencyKey, Json, Operators, Path};
use super::registration;
use crate::AppState;
use crate::auth::{IssuedToken, Role, mint};
use crate::db::RegistrationKind as Kind;
use crate::domain::check;

/// Routes.
pub fn router() -> Router<AppState> {
    Router::new()
        .route("/v1/tokens", post(create))
        .route("/v1/tokens/{id}", delete(revoke))
}

/// Body of `POST /v1/tokens`.
#[derive(Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct NewToken {
    /// `operator`, `rider` or `bike`.
    pub role: String,
    /// The rider of a rider token.
    #[serde(default)]
    pub rider_id: Option<String>,
    /// The bike of a bike token.
    #[serde(default)]
    pub bike_id: Option<String>,
    /// Lifetime in seconds (real time); none: no expiry.
    #[serde(default)]
    pub expires_in_s: Option<i64>,
}

/// Issue a token. With an `Idempotency-Key`, a retry of the same request is
/// answered 200 with a fresh token of the same role and subject, and the
/// token whose answer was lost is revoked (`db/registrations.rs`): a retry
/// used to leave a second live token that nobody held the secret of.
async fn create(
    State(s): State<AppState>,
    _: Allowed<Operators>,
    IdempotencyKey(key): IdempotencyKey,
    Json(b): Json<NewToken>,
) -> ApiResult<impl IntoResponse> {
    let role = Role::parse(&b.role)
        .ok_or_else(|| ApiError::new(Code::Invalid, "role: must be operator, rider or bike"))?;
    if let Some(e) = b.expires_in_s {
        if !(1..=10 * 365 * 86_400).contains(&e) {
            return Err(ApiError::new(
                Code::Invalid,
                "expires_in_s: must be 1 s to 10 years",
            ));
        }
    }
    match (role, &b.rider_id, &b.bike_id) {
        (Role::Operator, None, None) => {}
        (Role::Rider, Some(r), None) => {
            check::ident("rider_id", r)?;
            let rider = s
                .store
                .rider(r)
                .await?
                .ok_or_else(|| ApiError::new(Code::Invalid, "rider_id: no such rider"))?;
            // Retiring revokes a rider's tokens; a new one would undo that.
            if rider.retired_at.is_some() {
                return Err(Code::RiderRetired.into());
            }
        }
        (Role::Bike, None, Some(bk)) => {
            check::ident("bike_id", bk)?;
            let bike = s
                .store
                .bike(bk)
                .await?
                .ok_or_else(|| ApiError::new(Code::Invalid, "bike_id: no such bike"))?;
            // Retiring revokes a bike's tokens; a new one would undo that.
            if bike.status == "retired" {
                return Err(Code::BikeRetired.into());
            }
        }
        _ => {
            return Err(ApiError::new(
                Code::Invalid,
                "a rider token names rider_id, a bike token bike_id, an operator token neither",
            ));
        }
    }
    let request_json =
        serde_json::to_string(&b).map_err(|e| ApiError::new(Code::Internal, e.to_string()))?;
    let reg = registration::under_key(key.as_deref(), &request_json);
    let new = || {
        mint(
            role,
            b.rider_id.as_deref(),
            b.bike_id.as_deref(),
            b.expires_in_s,
        )
    };
    let issued = |status: StatusCode, t: IssuedToken| {
        (
            status,
            AxumJson(json!({"id": t.id, "token": t.token, "role": role.as_str()})),
        )
    };
    let (st, reg_ref) = (&s, reg.as_ref());
    // A token's "subject" is itself: the id is the new token's, made by `new`.
    let (status, (_, t)) = registration::register(
        &s,
        Kind::Token,
        reg_ref,
        String::new(),
        |_| new(),
        |row| async move { st.store.create_token(&row, reg_ref, st.now_ms()).await },
    )
    .await?;
    Ok(issued(status, t))
}

async fn revoke(
    State(s): State<AppState>,
    _: Allowed<Operators>,
    Path(id): Path<String>,
) -> ApiResult<impl IntoResponse> {
    check::ident("id", &id)?;
    if s.store
        .revoke_token(&id, chrono::Utc::now().timestamp_millis())
        .await?
    {
        Ok(StatusCode::NO_CONTENT)
    } else {
        Err(ApiError::new(Code::NotFound, "no live token with this id"))
    }
}
