//! The one error type of the API and its problem+json form (RFC 9457).
//!
//! Every handler returns `Result<_, ApiError>`; [`ApiError::status`] is the
//! single place that decides a status code. Database constraint names map to
//! 409 (uniqueness, state machine) or 422 (values); a 5xx's detail is logged,
//! never sent.

use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;

use crate::db::StoreError;
use crate::domain::Invalid;

/// Content type of every error body.
pub const PROBLEM_JSON: &str = "application/problem+json";

/// An API failure.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    /// 400: the request is malformed (bad JSON, wrong types, unknown fields, bad query).
    #[error("{0}")]
    BadRequest(String),
    /// 401: no, unknown, expired or revoked token.
    #[error("{0}")]
    Unauthorized(String),
    /// 403: authenticated, but this role may not do this.
    #[error("{0}")]
    Forbidden(String),
    /// 404: no such resource (or not yours).
    #[error("{0}")]
    NotFound(String),
    /// 405: the path exists, the method does not.
    #[error("method not allowed")]
    MethodNotAllowed,
    /// 409: conflicts with the current state.
    #[error("{0}")]
    Conflict(String),
    /// 410: the reservation expired.
    #[error("{0}")]
    Gone(String),
    /// 413: body over the limit.
    #[error("{0}")]
    PayloadTooLarge(String),
    /// 415: not `application/json`.
    #[error("{0}")]
    UnsupportedMediaType(String),
    /// 422: well-formed but invalid values.
    #[error("{0}")]
    Unprocessable(String),
    /// 503: the database is unreachable (readiness) or the request timed out.
    #[error("{0}")]
    Unavailable(String),
    /// 500: a bug or an unexpected database failure; the detail is only logged.
    #[error("internal: {0}")]
    Internal(String),
}

impl ApiError {
    /// The status of each variant: the one place that decides.
    pub fn status(&self) -> StatusCode {
        match self {
            Self::BadRequest(_) => StatusCode::BAD_REQUEST,
            Self::Unauthorized(_) => StatusCode::UNAUTHORIZED,
            Self::Forbidden(_) => StatusCode::FORBIDDEN,
            Self::NotFound(_) => StatusCode::NOT_FOUND,
            Self::MethodNotAllowed => StatusCode::METHOD_NOT_ALLOWED,
            Self::Conflict(_) => StatusCode::CONFLICT,
            Self::Gone(_) => StatusCode::GONE,
            Self::PayloadTooLarge(_) => StatusCode::PAYLOAD_TOO_LARGE,
            Self::UnsupportedMediaType(_) => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            Self::Unprocessable(_) => StatusCode::UNPROCESSABLE_ENTITY,
            Self::Unavailable(_) => StatusCode::SERVICE_UNAVAILABLE,
            Self::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }

    /// A problem document for a bare status (used by the fallback layer).
    pub fn from_status(status: StatusCode) -> Self {
        let text = status.canonical_reason().unwrap_or("error").to_owned();
        match status.as_u16() {
            400 => Self::BadRequest(text),
            401 => Self::Unauthorized(text),
            403 => Self::Forbidden(text),
            404 => Self::NotFound("no such resource".into()),
            405 => Self::MethodNotAllowed,
            408 | 503 => Self::Unavailable("the request took too long".into()),
            409 => Self::Conflict(text),
            410 => Self::Gone(text),
            413 => Self::PayloadTooLarge(text),
            415 => Self::UnsupportedMediaType(text),
            422 => Self::Unprocessable(text),
            _ => Self::Internal(format!("status {status}")),
        }
    }
}

#[derive(Serialize)]
struct Problem<'a> {
    r#type: &'a str,
    title: &'a str,
    status: u16,
    detail: String,
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let status = self.status();
        let detail = if status.is_server_error() && !matches!(self, Self::Unavailable(_)) {
            tracing::error!(error = %self, "request failed");
            "internal error; the details are in the server log".to_owned()
        } else {
            self.to_string()
        };
        let body = Problem {
            r#type: "about:blank",
            title: status.canonical_reason().unwrap_or("error"),
            status: status.as_u16(),
            detail,
        };
        let mut res = (status, serde_json::to_string(&body).unwrap_or_default()).into_response();
        res.headers_mut()
            .insert(header::CONTENT_TYPE, HeaderValue::from_static(PROBLEM_JSON));
        if status == StatusCode::UNAUTHORIZED {
            // RFC 9110 §11.6.1: a 401 names the scheme that would be accepted.
            res.headers_mut().insert(
                header::WWW_AUTHENTICATE,
                HeaderValue::from_static("Bearer realm=\"fleetd\""),
            );
        }
        if status == StatusCode::SERVICE_UNAVAILABLE {
            // Every 503 is transient (a busy planner or database, a timeout):
            // clients that honour it (the bike agent does) come back in a
            // second rather than at once.
            res.headers_mut()
                .insert(header::RETRY_AFTER, HeaderValue::from_static("1"));
        }
        res
    }
}

impl From<Invalid> for ApiError {
    fn from(e: Invalid) -> Self {
        Self::Unprocessable(e.to_string())
    }
}

impl From<StoreError> for ApiError {
    fn from(e: StoreError) -> Self {
        match e {
            StoreError::Conflict(c) => match c {
                "rentals_one_open_per_bike" => {
                    Self::Conflict("the bike already has an open rental".into())
                }
                "rentals_one_open_per_rider" => {
                    Self::Conflict("the rider already has an open rental".into())
                }
                "idempotency_key_reused" => Self::Unprocessable(
                    "Idempotency-Key was already used for a different request".into(),
                ),
                "rentals_state_transition" => {
                    Self::Conflict("the rental cannot change to that state now".into())
                }
                "lock_report_differs" => {
                    Self::Conflict("the rental is already closed by a different lock report".into())
                }
                "rental_not_started" => Self::Conflict(
                    "the ride has not started: the bike has not acknowledged an unlock".into(),
                ),
                "rental_never_started" => {
                    Self::Conflict("the rental ended before a ride started".into())
                }
                "unlock_not_requested" => {
                    Self::Conflict("the rider has not asked to unlock".into())
                }
                "rental_closed" => Self::Conflict("the rental is closed".into()),
                "rental_closed_before_ride" => Self::Conflict(
                    "an operator closed the rental before the ride started: keep the lock closed"
                        .into(),
                ),
                "rental_started" => {
                    Self::Conflict("the ride has started; it ends with the lock".into())
                }
                "bike_retired" => Self::Conflict("the bike is retired".into()),
                "bike_disabled" => Self::Conflict("the bike reports a fault".into()),
                "bike_unaccounted" => Self::Conflict(
                    "the bike lost contact on its last ride and has not reported since".into(),
                ),
                "rider_retired" => Self::Conflict("the rider is retired".into()),
                "bike_has_open_rental" => Self::Conflict("the bike has an open rental".into()),
                "bike_on_ride" => {
                    Self::Conflict("the bike is on a ride: its lock report ends the ride".into())
                }
                // A lock report that lost the race for its rider's profile
                // version five times running (`Store::lock_alone`): nothing
                // was written and a retry will succeed, so it is transient,
                // not a conflict a bike might take as final and drop.
                "profile_version" | "lock_raced" => Self::Unavailable(
                    "other reports of this rider were applied meanwhile; retry in a second".into(),
                ),
                "registrations_pkey" => Self::Conflict(
                    "a registration with this Idempotency-Key is being made; retry".into(),
                ),
                "bikes_pkey" => Self::Conflict("a bike with this id exists".into()),
                "riders_pkey" => Self::Conflict("a rider with this id exists".into()),
                other => Self::Conflict(format!("conflict ({other})")),
            },
            StoreError::Invalid(c) => {
                Self::Unprocessable(format!("the value breaks a rule of the data ({c})"))
            }
            StoreError::NotFound(what) => Self::NotFound(format!("no such {what}")),
            StoreError::Forbidden(why) => Self::Forbidden(why.into()),
            StoreError::Gone => Self::Gone("the reservation expired".into()),
            StoreError::Domain(i) => i.into(),
            StoreError::Busy(e) => {
                tracing::warn!(error = %e, "database busy; answered 503");
                Self::Unavailable("the database is busy; retry in a second".into())
            }
            StoreError::Db(e) => Self::Internal(e.to_string()),
        }
    }
}

/// Result of a handler.
pub type ApiResult<T> = Result<T, ApiError>;

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_busy_database_is_a_503_with_retry_after_that_names_no_internals() {
        let res = ApiError::from(StoreError::Busy(sqlx::Error::PoolTimedOut)).into_response();
        assert_eq!(res.status(), StatusCode::SERVICE_UNAVAILABLE);
        assert_eq!(res.headers()[header::RETRY_AFTER], "1");
        assert_eq!(res.headers()[header::CONTENT_TYPE], PROBLEM_JSON);
        let body = axum::body::to_bytes(res.into_body(), 4096).await.unwrap();
        let body = String::from_utf8(body.to_vec()).unwrap();
        assert!(body.contains("retry in a second"), "{body}");
        assert!(!body.to_lowercase().contains("pool"), "{body}");
        // A lock report that kept losing its rider's profile race is transient too.
        let res = ApiError::from(StoreError::Conflict("profile_version")).into_response();
        assert_eq!(res.status(), StatusCode::SERVICE_UNAVAILABLE);
        assert_eq!(res.headers()[header::RETRY_AFTER], "1");
        // A 401 names its scheme.
        let res = ApiError::Unauthorized("no token".into()).into_response();
        assert_eq!(
            res.headers()[header::WWW_AUTHENTICATE],
            "Bearer realm=\"fleetd\""
        );
        // Other errors carry no Retry-After.
        let res = ApiError::Conflict("x".into()).into_response();
        assert!(res.headers().get(header::RETRY_AFTER).is_none());
    }
}
