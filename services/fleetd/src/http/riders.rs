//! Riders: registration (operators), profile ψ and rental history with receipts.

use axum::Router;
use axum::extract::State;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Json as AxumJson, Response};
use axum::routing::{get, post};
use chrono::{DateTime, Utc};
use serde::{Deserialize, Serialize};
use serde_json::json;

use super::error::{ApiError, ApiResult, Code};
use super::extract::{
    Allowed, IdempotencyKey, Json, Operators, Path, Query, RiderSelf, TheRiderOrOperators,
};
use super::registration;
use super::views;
use crate::AppState;
use crate::auth::{IssuedToken, new_id};
use crate::clock::{from_ms, rfc3339};
use crate::db::RegistrationKind as Kind;
use crate::domain::check;

/// Routes.
pub fn router() -> Router<AppState> {
    Router::new()
        .route("/v1/riders", post(create))
        .route("/v1/riders/me/profile", get(my_profile))
        .route("/v1/riders/me/rentals", get(my_rentals))
        .route("/v1/riders/{id}", get(get_rider).delete(retire))
        .route("/v1/riders/{id}/profile", get(profile))
        .route("/v1/riders/{id}/rentals", get(rentals))
}

/// Body of `POST /v1/riders`.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NewRider {
    /// Chosen id (generated when absent).
    #[serde(default)]
    pub id: Option<String>,
    /// Display name.
    #[serde(default)]
    pub name: Option<String>,
    /// `sedentary`, `fit` (default) or `athletic`: selects ems-core's default profile.
    #[serde(default)]
    pub rider_type: Option<String>,
}

/// Register a rider and their first token. With an `Idempotency-Key`, a
/// retry of the same request gets the same rider (200) with a fresh token
/// (`db/registrations.rs`).
async fn create(
    State(s): State<AppState>,
    _: Allowed<Operators>,
    IdempotencyKey(key): IdempotencyKey,
    Json(b): Json<NewRider>,
) -> ApiResult<Response> {
    if let Some(id) = &b.id {
        check::ident("id", id)?;
        // `/v1/riders/me/…` is the caller's own: a rider named `me` could
        // never be read by an operator.
        if id == "me" {
            return Err(crate::domain::Invalid::new(
                "id",
                "`me` is reserved: /v1/riders/me is the caller",
            )
            .into());
        }
    }
    let name = b.name.clone().unwrap_or_default();
    check::text("name", &name, 200)?;
    crate::domain::setpoint::rider_type(b.rider_type.as_deref())?;
    let request_json =
        serde_json::to_string(&b).map_err(|e| ApiError::new(Code::Internal, e.to_string()))?;
    let reg = registration::under_key(key.as_deref(), &request_json);
    let id = b.id.clone().unwrap_or_else(|| new_id("rider"));
    let (st, reg_ref, name, rider_type) = (&s, reg.as_ref(), &name, b.rider_type.as_deref());
    let (status, found) = registration::register(
        &s,
        Kind::Rider,
        reg_ref,
        id.clone(),
        first_token,
        |row| async move {
            st.store
                .create_rider(&id, name, rider_type, &row, reg_ref, st.now_ms())
                .await
                .map(|_| ())
        },
    )
    .await?;
    registered(&s, status, found).await
}

/// The answer of a registration: the rider as they are now and their token.
async fn registered(
    s: &AppState,
    status: StatusCode,
    (id, tok): (String, IssuedToken),
) -> ApiResult<Response> {
    let row = s
        .store
        .rider(&id)
        .await?
        .ok_or_else(|| ApiError::new(Code::NotFound, "no such rider"))?;
    Ok((
        status,
        AxumJson(
            json!({"rider": views::Rider::from(&row), "token": tok.token, "token_id": tok.id}),
        ),
    )
        .into_response())
}

/// Operators see everyone; a rider only themself ([`TheRiderOrOperators`]).
async fn get_rider(
    State(s): State<AppState>,
    _: Allowed<TheRiderOrOperators>,
    Path(id): Path<String>,
) -> ApiResult<impl IntoResponse> {
    let row = s
        .store
        .rider(&id)
        .await?
        .ok_or_else(|| ApiError::new(Code::NotFound, "no such rider"))?;
    Ok(AxumJson(views::Rider::from(&row)))
}

async fn retire(
    State(s): State<AppState>,
    _: Allowed<Operators>,
    Path(id): Path<String>,
) -> ApiResult<impl IntoResponse> {
    if s.store.retire_rider(&id, s.now_ms()).await? {
        Ok(StatusCode::NO_CONTENT)
    } else {
        Err(ApiError::new(Code::NotFound, "no such active rider"))
    }
}

async fn profile_of(s: &AppState, id: &str) -> ApiResult<views::Profile> {
    let row = s
        .store
        .rider(id)
        .await?
        .ok_or_else(|| ApiError::new(Code::NotFound, "no such rider"))?;
    Ok(views::Profile::from(&row))
}

async fn my_profile(
    State(s): State<AppState>,
    Allowed(me): Allowed<RiderSelf>,
) -> ApiResult<impl IntoResponse> {
    Ok(AxumJson(profile_of(&s, &me).await?))
}

async fn profile(
    State(s): State<AppState>,
    _: Allowed<TheRiderOrOperators>,
    Path(id): Path<String>,
) -> ApiResult<impl IntoResponse> {
    Ok(AxumJson(profile_of(&s, &id).await?))
}

/// Paging of a rental history.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Page {
    /// At most this many (1–100, default 20).
    #[serde(default)]
    pub limit: Option<i64>,
    /// Only rentals reserved before this time (the previous page's `next_before`).
    #[serde(default)]
    pub before: Option<DateTime<Utc>>,
    /// With `before`, also the rentals reserved at that very time whose id
    /// sorts before this one (the previous page's `next_before_id`).
    ///
    /// Why: the time alone is not a cursor. Several rentals of one rider can
    /// share a `reserved_at` (a manual clock that did not move, or the same
    /// millisecond), and `reserved_at < before` skipped all but the first of
    /// them; (time, id) is the page order, so it is the cursor.
    #[serde(default)]
    pub before_id: Option<String>,
}

async fn history(s: &AppState, id: &str, p: Page) -> ApiResult<serde_json::Value> {
    let limit = p.limit.unwrap_or(20);
    if !(1..=100).contains(&limit) {
        return Err(ApiError::new(Code::Invalid, "limit: must be 1 to 100"));
    }
    s.store
        .rider(id)
        .await?
        .ok_or_else(|| ApiError::new(Code::NotFound, "no such rider"))?;
    if let Some(b) = &p.before_id {
        if p.before.is_none() {
            return Err(ApiError::new(
                Code::Invalid,
                "before_id: give it with before (the previous page's next_before)",
            ));
        }
        check::ident("before_id", b)?;
    }
    // Rounded up to the millisecond, not down: times are stored in whole
    // milliseconds, and a `before` between two of them (a client's own clock
    // reading, with micro- or nanoseconds) cut down to the one below left out
    // the rentals reserved at that millisecond, which are before it.
    let before = p.before.map(ceil_ms).unwrap_or(i64::MAX);
    // No id: nothing sorts before "", so only times strictly before `before`.
    let before_id = p.before_id.as_deref().unwrap_or("");
    let rows = s.store.rider_rentals(id, before, before_id, limit).await?;
    let last = rows.last().filter(|_| rows.len() as i64 == limit);
    let next = last.map(|r| rfc3339(from_ms(r.reserved_at)));
    let next_id = last.map(|r| r.id.clone());
    let list: Vec<views::Rental> = rows.iter().map(views::Rental::from).collect();
    Ok(json!({"rentals": list, "next_before": next, "next_before_id": next_id}))
}

/// `t` in milliseconds since the epoch, rounded up.
fn ceil_ms(t: DateTime<Utc>) -> i64 {
    let ms = t.timestamp_millis();
    if t.timestamp_subsec_nanos() % 1_000_000 == 0 {
        ms
    } else {
        ms.saturating_add(1)
    }
}

async fn my_rentals(
    State(s): State<AppState>,
    Allowed(me): Allowed<RiderSelf>,
    Query(p): Query<Page>,
) -> ApiResult<impl IntoResponse> {
    Ok(AxumJson(history(&s, &me, p).await?))
}

async fn rentals(
    State(s): State<AppState>,
    _: Allowed<TheRiderOrOperators>,
    Path(id): Path<String>,
    Query(p): Query<Page>,
) -> ApiResult<impl IntoResponse> {
    Ok(AxumJson(history(&s, &id, p).await?))
}

/// The first token of the rider `id`: the secret and the row.
fn first_token(id: &str) -> (crate::auth::IssuedToken, crate::db::NewToken) {
    crate::auth::mint(crate::auth::Role::Rider, Some(id), None, None)
}
