//! Tokens: operators issue and revoke credentials for riders, bikes and other operators.

use axum::Router;
use axum::extract::State;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Json as AxumJson};
use axum::routing::{delete, post};
use serde::Deserialize;
use serde_json::json;

use super::error::{ApiError, ApiResult};
use super::extract::{Auth, Json, Path};
use crate::AppState;
use crate::auth::{Role, create_token};
use crate::domain::check;

/// Routes.
pub fn router() -> Router<AppState> {
    Router::new()
        .route("/v1/tokens", post(create))
        .route("/v1/tokens/{id}", delete(revoke))
}

/// Body of `POST /v1/tokens`.
#[derive(Debug, Deserialize)]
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

async fn create(
    State(s): State<AppState>,
    auth: Auth,
    Json(b): Json<NewToken>,
) -> ApiResult<impl IntoResponse> {
    auth.operator()?;
    let role = Role::parse(&b.role)
        .ok_or_else(|| ApiError::Unprocessable("role: must be operator, rider or bike".into()))?;
    if let Some(e) = b.expires_in_s {
        if !(1..=10 * 365 * 86_400).contains(&e) {
            return Err(ApiError::Unprocessable(
                "expires_in_s: must be 1 s to 10 years".into(),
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
                .ok_or_else(|| ApiError::Unprocessable("rider_id: no such rider".into()))?;
            // Retiring revokes a rider's tokens; a new one would undo that.
            if rider.retired_at.is_some() {
                return Err(ApiError::Conflict("the rider is retired".into()));
            }
        }
        (Role::Bike, None, Some(bk)) => {
            check::ident("bike_id", bk)?;
            let bike = s
                .store
                .bike(bk)
                .await?
                .ok_or_else(|| ApiError::Unprocessable("bike_id: no such bike".into()))?;
            // Retiring revokes a bike's tokens; a new one would undo that.
            if bike.status == "retired" {
                return Err(ApiError::Conflict("the bike is retired".into()));
            }
        }
        _ => {
            return Err(ApiError::Unprocessable(
                "a rider token names rider_id, a bike token bike_id, an operator token neither"
                    .into(),
            ));
        }
    }
    let t = create_token(
        &s.store,
        role,
        b.rider_id.as_deref(),
        b.bike_id.as_deref(),
        b.expires_in_s,
    )
    .await?;
    Ok((
        StatusCode::CREATED,
        AxumJson(json!({"id": t.id, "token": t.token, "role": role.as_str()})),
    ))
}

async fn revoke(
    State(s): State<AppState>,
    auth: Auth,
    Path(id): Path<String>,
) -> ApiResult<impl IntoResponse> {
    auth.operator()?;
    check::ident("id", &id)?;
    if s.store
        .revoke_token(&id, chrono::Utc::now().timestamp_millis())
        .await?
    {
        Ok(StatusCode::NO_CONTENT)
    } else {
        Err(ApiError::NotFound("no live token with this id".into()))
    }
}
