//! The one error type of the API and its problem+json form (RFC 9457).
//!
//! Every handler returns `Result<_, ApiError>`. An [`ApiError`] is a [`Code`]
//! and a sentence for a person; the table of codes below is the single place
//! that decides, for each cause, its status, the `code` member clients branch
//! on and its default sentence. The store's constraint names are codes of
//! their own (409 for uniqueness and the state machine, 422 for a reused
//! Idempotency-Key); a 5xx's sentence is logged, never sent, except the 503s,
//! which say what to wait for.

use std::borrow::Cow;

use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;

use crate::db::StoreError;
use crate::domain::Invalid;

/// Content type of every error body.
pub const PROBLEM_JSON: &str = "application/problem+json";

/// The table of codes: each row is a variant of [`Code`] (its doc comment is
/// what the code means), its status, its name on the wire and its default
/// sentence. One table, so the enum, [`Code::ALL`] (which `openapi.yaml` is
/// checked against) and the status of each code cannot drift apart.
macro_rules! codes {
    ($($(#[doc = $doc:literal])+ $variant:ident => $status:ident, $name:literal, $detail:literal;)+) => {
        /// Why fleetd refused a request: the problem body's `code` member (an
        /// RFC 9457 extension), a stable snake_case name a client may branch
        /// on where the status alone does not tell the cases apart (which
        /// open rental is in the way, whether a token expired or was revoked).
        /// The `detail` is for people and may change; the code does not.
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        pub enum Code {
            $($(#[doc = $doc])+ $variant,)+
        }

        impl Code {
            /// Every code the server can send, in table order.
            pub const ALL: &'static [Code] = &[$(Code::$variant),+];

            /// The code's row: status, name, default sentence.
            fn row(self) -> (StatusCode, &'static str, &'static str) {
                match self {
                    $(Code::$variant => (StatusCode::$status, $name, $detail),)+
                }
            }
        }
    };
}

codes! {
    /// 400: the request is malformed (not JSON, wrong types, missing or
    /// unknown fields, an unparsable query or header). Fix the request.
    BadRequest => BAD_REQUEST, "bad_request", "the request is malformed";
    /// 401: no `Authorization: Bearer` token was sent.
    TokenMissing => UNAUTHORIZED, "token_missing", "send a token: Authorization: Bearer <token>";
    /// 401: fleetd knows no such token (a typo, another deployment's).
    TokenUnknown => UNAUTHORIZED, "token_unknown", "unknown token";
    /// 401: the token was revoked (a retired bike or rider, a stolen
    /// credential): a new one must be issued, retrying will not help.
    TokenRevoked => UNAUTHORIZED, "token_revoked", "the token was revoked";
    /// 401: the token's lifetime is over: ask for a fresh one.
    TokenExpired => UNAUTHORIZED, "token_expired", "the token expired";
    /// 403: the token's role may not call this endpoint (the detail says who may).
    WrongRole => FORBIDDEN, "wrong_role", "this role may not do this";
    /// 403: the role may, but the bike or rental named is another bike's,
    /// or a rider named another rider.
    NotYours => FORBIDDEN, "not_yours", "this belongs to someone else";
    /// 404: no such resource (or another rider's, whose existence is private).
    NotFound => NOT_FOUND, "not_found", "no such resource";
    /// 405: the path exists, the method does not.
    MethodNotAllowed => METHOD_NOT_ALLOWED, "method_not_allowed", "method not allowed";
    /// 409: the bike has an open rental (another rider's reservation or
    /// ride): choose another bike.
    RentalsOneOpenPerBike => CONFLICT, "rentals_one_open_per_bike", "the bike already has an open rental";
    /// 409: the rider has an open rental already: close it (or wait for its
    /// lock report) before reserving again; any bike would be refused.
    RentalsOneOpenPerRider => CONFLICT, "rentals_one_open_per_rider", "the rider already has an open rental";
    /// 409: the rental's state machine does not allow this move now.
    RentalsStateTransition => CONFLICT, "rentals_state_transition", "the rental cannot change to that state now";
    /// 409: the rental was completed by a different lock report; this one
    /// is refused for good (a retry of the same report gets the first answer).
    LockReportDiffers => CONFLICT, "lock_report_differs", "the rental is already closed by a different lock report";
    /// 409: a lock report for a ride that has not started: the bike has not
    /// acknowledged an unlock.
    RentalNotStarted => CONFLICT, "rental_not_started", "the ride has not started: the bike has not acknowledged an unlock";
    /// 409: a lock report for a rental that ended (cancelled, expired,
    /// closed) before any ride started: drop the report.
    RentalNeverStarted => CONFLICT, "rental_never_started", "the rental ended before a ride started";
    /// 409: an unlock acknowledgement for a rental whose rider has not asked to unlock.
    UnlockNotRequested => CONFLICT, "unlock_not_requested", "the rider has not asked to unlock";
    /// 409: the rental is closed; nothing more can happen to it.
    RentalClosed => CONFLICT, "rental_closed", "the rental is closed";
    /// 409: an unlock acknowledgement for a rental an operator closed before
    /// the ride started: the bike keeps its lock closed.
    RentalClosedBeforeRide => CONFLICT, "rental_closed_before_ride", "an operator closed the rental before the ride started: keep the lock closed";
    /// 409: a cancel of a rental whose ride has started: the lock report ends it.
    RentalStarted => CONFLICT, "rental_started", "the ride has started; it ends with the lock";
    /// 409: the bike is retired (no reservations, reports or tokens).
    BikeRetired => CONFLICT, "bike_retired", "the bike is retired";
    /// 409: the bike reports a fault and cannot be reserved.
    BikeDisabled => CONFLICT, "bike_disabled", "the bike reports a fault";
    /// 409: the bike lost contact on its last ride (or was force-closed on
    /// one) and has not reported since: its place and charge are unknown.
    BikeUnaccounted => CONFLICT, "bike_unaccounted", "the bike lost contact on its last ride and has not reported since";
    /// 409: the rider is retired (no reservations or tokens).
    RiderRetired => CONFLICT, "rider_retired", "the rider is retired";
    /// 409: a retirement of a bike that has an open rental.
    BikeHasOpenRental => CONFLICT, "bike_has_open_rental", "the bike has an open rental";
    /// 409: an idle report from a bike on a ride: its lock report ends the ride.
    BikeOnRide => CONFLICT, "bike_on_ride", "the bike is on a ride: its lock report ends the ride";
    /// 409: a registration under this Idempotency-Key is being made by a
    /// concurrent request: retry, and get its answer.
    RegistrationsPkey => CONFLICT, "registrations_pkey", "a registration with this Idempotency-Key is being made; retry";
    /// 409: a bike with the chosen id exists (without an Idempotency-Key
    /// nothing says the request is a retry).
    BikesPkey => CONFLICT, "bikes_pkey", "a bike with this id exists";
    /// 409: a rider with the chosen id exists.
    RidersPkey => CONFLICT, "riders_pkey", "a rider with this id exists";
    /// 409: `PUT /v1/clock` on a fleetd that runs on the system clock.
    ClockNotManual => CONFLICT, "clock_not_manual", "the clock is the system clock; start fleetd with CLOCK=manual";
    /// 409: a constraint fleetd has no name for refused the change (the
    /// detail names it); treat it as final.
    Conflict => CONFLICT, "conflict", "the change conflicts with the stored data";
    /// 410: the reservation expired (also answered to the request that finds
    /// it past its deadline, which expires it).
    ReservationExpired => GONE, "reservation_expired", "the reservation expired";
    /// 413: the body is larger than `MAX_BODY_BYTES`.
    PayloadTooLarge => PAYLOAD_TOO_LARGE, "payload_too_large", "the body is larger than the limit";
    /// 415: the body was not sent as `application/json`.
    UnsupportedMediaType => UNSUPPORTED_MEDIA_TYPE, "unsupported_media_type", "the body must be sent with Content-Type: application/json";
    /// 422: a value is out of range or breaks a rule (the detail names the field).
    Invalid => UNPROCESSABLE_ENTITY, "invalid", "a value is invalid";
    /// 422: the long poll's `wait_s` is above this server's `LONG_POLL_MAX_S`
    /// (the detail gives the maximum): ask again with a shorter window. A
    /// code of its own, so that a bike can tell it from any other 422.
    PollWindowTooLong => UNPROCESSABLE_ENTITY, "poll_window_too_long", "wait_s is longer than this server's long-poll maximum";
    /// 422: the Idempotency-Key was used before for a different request:
    /// nothing was done; use a new key for a new request.
    IdempotencyKeyReused => UNPROCESSABLE_ENTITY, "idempotency_key_reused", "Idempotency-Key was already used for a different request";
    /// 500: a bug or an unexpected database failure; the details are only in
    /// the server log.
    Internal => INTERNAL_SERVER_ERROR, "internal", "internal error; the details are in the server log";
    /// 503: the database is busy (no connection in time, a lock or
    /// serialization conflict, too many clients): retry after `Retry-After`.
    DatabaseBusy => SERVICE_UNAVAILABLE, "database_busy", "the database is busy; retry in a second";
    /// 503: a lock report lost the race for its rider's profile to other
    /// reports several times running; nothing was written, retry.
    LockRaced => SERVICE_UNAVAILABLE, "lock_raced", "other reports of this rider were applied meanwhile; retry in a second";
    /// 503: every planner permit (`PLAN_CONCURRENCY`) is taken: retry.
    PlannerBusy => SERVICE_UNAVAILABLE, "planner_busy", "the planner is busy with other routes; retry in a second";
    /// 503: `/readyz`: the database does not answer.
    NotReady => SERVICE_UNAVAILABLE, "not_ready", "the database does not answer; the cause is in the server log";
    /// 503: the request took longer than `REQUEST_TIMEOUT_S`. It may have
    /// been applied: retry what is idempotent (lock reports, requests with
    /// an Idempotency-Key).
    Timeout => SERVICE_UNAVAILABLE, "timeout", "the request took too long";
}

impl Code {
    /// The status this code is answered with.
    pub fn status(self) -> StatusCode {
        self.row().0
    }

    /// The name on the wire.
    pub fn as_str(self) -> &'static str {
        self.row().1
    }

    /// The code of this name. The store names a refusal by its constraint
    /// (`rentals_one_open_per_rider`, `bike_retired`, ...), and the code of
    /// a store refusal is that name, so this is how one becomes the other.
    pub fn named(name: &str) -> Option<Self> {
        Self::ALL.iter().copied().find(|c| c.as_str() == name)
    }
}

impl std::fmt::Display for Code {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// An API failure: its cause ([`Code`], which decides the status) and a
/// sentence for a person.
#[derive(Debug, thiserror::Error)]
#[error("{detail}")]
pub struct ApiError {
    code: Code,
    detail: Cow<'static, str>,
}

impl ApiError {
    /// A failure of `code` with a sentence more specific than the code's
    /// own (which field, which role may).
    pub fn new(code: Code, detail: impl Into<Cow<'static, str>>) -> Self {
        Self {
            code,
            detail: detail.into(),
        }
    }

    /// The cause.
    pub fn code(&self) -> Code {
        self.code
    }

    /// The status of the answer.
    pub fn status(&self) -> StatusCode {
        self.code.status()
    }

    /// A problem document for a bare status (used by the fallback layer):
    /// the framework's refusals (a timeout, a rejection fleetd did not wrap)
    /// get the code of their status. fleetd sends no other bare status; one
    /// that shows up is logged and answered as malformed (4xx) or internal.
    pub fn from_status(status: StatusCode) -> Self {
        match status.as_u16() {
            400 => Code::BadRequest.into(),
            404 => Code::NotFound.into(),
            405 => Code::MethodNotAllowed.into(),
            408 | 503 => Code::Timeout.into(),
            413 => Code::PayloadTooLarge.into(),
            415 => Code::UnsupportedMediaType.into(),
            422 => Code::Invalid.into(),
            _ => {
                tracing::warn!(%status, "a bare status reached the problem layer");
                let code = if status.is_client_error() {
                    Code::BadRequest
                } else {
                    Code::Internal
                };
                Self::new(code, status.canonical_reason().unwrap_or("error"))
            }
        }
    }
}

impl From<Code> for ApiError {
    /// A failure with the code's own sentence.
    fn from(code: Code) -> Self {
        Self::new(code, code.row().2)
    }
}

#[derive(Serialize)]
struct Problem<'a> {
    r#type: &'a str,
    title: &'a str,
    status: u16,
    detail: Cow<'static, str>,
    code: &'static str,
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let status = self.status();
        let detail = if self.code == Code::Internal {
            tracing::error!(error = %self, "request failed");
            Cow::Borrowed(Code::Internal.row().2)
        } else {
            self.detail
        };
        let body = Problem {
            r#type: "about:blank",
            title: status.canonical_reason().unwrap_or("error"),
            status: status.as_u16(),
            detail,
            code: self.code.as_str(),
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
        Self::new(Code::Invalid, e.to_string())
    }
}

impl From<StoreError> for ApiError {
    fn from(e: StoreError) -> Self {
        match e {
            // A lock report that lost the race for its rider's profile
            // version five times running (`Store::lock_alone`): nothing was
            // written and a retry will succeed, so it is transient, not a
            // conflict a bike might take as final and drop.
            StoreError::Conflict("profile_version") => Code::LockRaced.into(),
            StoreError::Conflict(c) => match Code::named(c) {
                Some(code) => code.into(),
                None => Self::new(Code::Conflict, format!("conflict ({c})")),
            },
            StoreError::Invalid(c) => Self::new(
                Code::Invalid,
                format!("the value breaks a rule of the data ({c})"),
            ),
            StoreError::NotFound(what) => Self::new(Code::NotFound, format!("no such {what}")),
            StoreError::Forbidden(why) => Self::new(Code::NotYours, why),
            StoreError::Gone => Code::ReservationExpired.into(),
            StoreError::Domain(i) => i.into(),
            StoreError::Busy(e) => {
                tracing::warn!(error = %e, "database busy; answered 503");
                Code::DatabaseBusy.into()
            }
            StoreError::Db(e) => Self::new(Code::Internal, e.to_string()),
        }
    }
}

/// Result of a handler.
pub type ApiResult<T> = Result<T, ApiError>;

#[cfg(test)]
mod tests {
    use super::*;

    async fn problem(res: Response) -> serde_json::Value {
        let bytes = axum::body::to_bytes(res.into_body(), 4096).await.unwrap();
        serde_json::from_slice(&bytes).unwrap()
    }

    #[tokio::test]
    async fn a_busy_database_is_a_503_with_retry_after_that_names_no_internals() {
        let res = ApiError::from(StoreError::Busy(sqlx::Error::PoolTimedOut)).into_response();
        assert_eq!(res.status(), StatusCode::SERVICE_UNAVAILABLE);
        assert_eq!(res.headers()[header::RETRY_AFTER], "1");
        assert_eq!(res.headers()[header::CONTENT_TYPE], PROBLEM_JSON);
        let body = problem(res).await;
        assert_eq!(body["code"], "database_busy");
        let text = body.to_string();
        assert!(text.contains("retry in a second"), "{text}");
        assert!(!text.to_lowercase().contains("pool"), "{text}");
        // A lock report that kept losing its rider's profile race is transient too.
        let res = ApiError::from(StoreError::Conflict("profile_version")).into_response();
        assert_eq!(res.status(), StatusCode::SERVICE_UNAVAILABLE);
        assert_eq!(res.headers()[header::RETRY_AFTER], "1");
        assert_eq!(problem(res).await["code"], "lock_raced");
        // A 401 names its scheme.
        let res = ApiError::from(Code::TokenMissing).into_response();
        assert_eq!(
            res.headers()[header::WWW_AUTHENTICATE],
            "Bearer realm=\"fleetd\""
        );
        // Other errors carry no Retry-After.
        let res = ApiError::from(Code::BikeRetired).into_response();
        assert!(res.headers().get(header::RETRY_AFTER).is_none());
    }

    #[test]
    fn codes_are_unique_snake_case_names() {
        let mut seen = std::collections::HashSet::new();
        for c in Code::ALL {
            let name = c.as_str();
            assert!(seen.insert(name), "{name} twice");
            assert!(
                !name.is_empty() && name.bytes().all(|b| b.is_ascii_lowercase() || b == b'_'),
                "{name}"
            );
            assert_eq!(Code::named(name), Some(*c));
        }
    }

    /// Every name the store refuses a change with becomes the code of that
    /// name, with its status; the ones fleetd has no code for are a generic
    /// 409 that names them, and the transient ones are 503s.
    #[test]
    fn store_refusals_become_the_code_of_their_constraint() {
        let named = [
            ("rentals_one_open_per_bike", 409),
            ("rentals_one_open_per_rider", 409),
            ("rentals_state_transition", 409),
            ("lock_report_differs", 409),
            ("rental_not_started", 409),
            ("rental_never_started", 409),
            ("unlock_not_requested", 409),
            ("rental_closed", 409),
            ("rental_closed_before_ride", 409),
            ("rental_started", 409),
            ("bike_retired", 409),
            ("bike_disabled", 409),
            ("bike_unaccounted", 409),
            ("rider_retired", 409),
            ("bike_has_open_rental", 409),
            ("bike_on_ride", 409),
            ("registrations_pkey", 409),
            ("bikes_pkey", 409),
            ("riders_pkey", 409),
            ("idempotency_key_reused", 422),
            ("lock_raced", 503),
        ];
        for (name, status) in named {
            let e = ApiError::from(StoreError::Conflict(name));
            assert_eq!((e.code().as_str(), e.status().as_u16()), (name, status));
        }
        let e = ApiError::from(StoreError::Conflict("events_append_only"));
        assert_eq!(e.code(), Code::Conflict);
        assert!(e.to_string().contains("events_append_only"), "{e}");
        let cases = [
            (StoreError::Gone, Code::ReservationExpired),
            (StoreError::Forbidden("another's"), Code::NotYours),
            (StoreError::NotFound("rental"), Code::NotFound),
            (StoreError::Invalid("check"), Code::Invalid),
            (StoreError::Db(sqlx::Error::RowNotFound), Code::Internal),
        ];
        for (e, code) in cases {
            assert_eq!(ApiError::from(e).code(), code);
        }
    }

    #[tokio::test]
    async fn an_internal_error_sends_its_code_and_not_its_cause() {
        let res = ApiError::new(Code::Internal, "the secret cause").into_response();
        assert_eq!(res.status(), StatusCode::INTERNAL_SERVER_ERROR);
        let body = problem(res).await;
        assert_eq!(body["code"], "internal");
        assert!(!body.to_string().contains("secret"), "{body}");
    }
}
