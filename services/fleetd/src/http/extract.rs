//! Extractors that turn every rejection into an [`ApiError`] (so a client
//! always gets problem+json), authenticate the caller and, with [`Allowed`]
//! and its [`Rule`]s, check the caller's role before anything else of the
//! request is read.

use axum::extract::rejection::{JsonRejection, PathRejection, QueryRejection};
use axum::extract::{FromRef, FromRequest, FromRequestParts, RawPathParams, Request};
use axum::http::StatusCode;
use axum::http::request::Parts;
use serde::de::DeserializeOwned;

use super::error::{ApiError, Code};
use crate::AppState;
use crate::auth::{Principal, Refused, authenticate};

/// A JSON body: 415 without `application/json`, 413 over the limit, 400 when
/// it is not JSON or does not fit the schema (wrong types, missing or unknown fields).
#[derive(Debug, Clone, Copy, Default)]
pub struct Json<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned> FromRequest<S> for Json<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        match axum::Json::<T>::from_request(req, state).await {
            Ok(axum::Json(v)) => Ok(Self(v)),
            Err(JsonRejection::MissingJsonContentType(_)) => Err(Code::UnsupportedMediaType.into()),
            Err(JsonRejection::JsonDataError(e)) => Err(ApiError::new(
                Code::BadRequest,
                format!("the body does not match the schema: {}", e.body_text()),
            )),
            Err(JsonRejection::JsonSyntaxError(e)) => Err(ApiError::new(
                Code::BadRequest,
                format!("the body is not valid JSON: {}", e.body_text()),
            )),
            Err(e) if e.status() == StatusCode::PAYLOAD_TOO_LARGE => {
                Err(Code::PayloadTooLarge.into())
            }
            Err(e) => Err(ApiError::new(Code::BadRequest, e.body_text())),
        }
    }
}

/// Query parameters: 400 when they do not parse.
#[derive(Debug, Clone, Copy, Default)]
pub struct Query<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned> FromRequestParts<S> for Query<T> {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Self::Rejection> {
        axum::extract::Query::<T>::from_request_parts(parts, state)
            .await
            .map(|q| Self(q.0))
            .map_err(|e: QueryRejection| ApiError::new(Code::BadRequest, e.body_text()))
    }
}

/// Path parameters: 400 when they do not parse.
#[derive(Debug, Clone, Copy, Default)]
pub struct Path<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned + Send> FromRequestParts<S> for Path<T> {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Self::Rejection> {
        axum::extract::Path::<T>::from_request_parts(parts, state)
            .await
            .map(|p| Self(p.0))
            .map_err(|e: PathRejection| ApiError::new(Code::BadRequest, e.body_text()))
    }
}

/// The authenticated caller (`Authorization: Bearer <token>`), whatever its
/// role: for handlers that decide on the row they act on (a rental's rider
/// or bike) and read nothing else of the request first. A handler that reads
/// a query, a body or an `Idempotency-Key` takes [`Allowed`] instead.
#[derive(Debug, Clone)]
pub struct Auth(pub Principal);

impl<S: Send + Sync> FromRequestParts<S> for Auth
where
    AppState: FromRef<S>,
{
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Self::Rejection> {
        let app = AppState::from_ref(state);
        let token = bearer(parts).ok_or(Code::TokenMissing)?;
        match authenticate(&app.store, &token).await? {
            Ok(p) => Ok(Self(p)),
            Err(Refused::Unknown) => Err(Code::TokenUnknown.into()),
            Err(Refused::Revoked) => Err(Code::TokenRevoked.into()),
            Err(Refused::Expired) => Err(Code::TokenExpired.into()),
        }
    }
}

/// The bearer token of a request, from `Authorization`.
pub fn bearer(parts: &Parts) -> Option<String> {
    if let Some(h) = parts.headers.get(axum::http::header::AUTHORIZATION) {
        let s = h.to_str().ok()?;
        let (scheme, rest) = s.split_once(' ')?;
        return scheme
            .eq_ignore_ascii_case("bearer")
            .then(|| rest.trim().to_owned());
    }
    None
}

impl Auth {
    /// Only operators.
    pub fn operator(&self) -> Result<(), ApiError> {
        Operators::check(&self.0, None)
    }

    /// Only the bike `bike_id` itself.
    pub fn bike(&self, bike_id: &str) -> Result<(), ApiError> {
        TheBike::check(&self.0, Some(bike_id)).map(drop)
    }
}

/// Who may call an endpoint, decided from the token and the path's `{id}`
/// alone, so that [`Allowed`] can decide before the request's query and
/// body are read.
pub trait Rule {
    /// What the handler learns of an admitted caller.
    type Caller;

    /// The admitted caller, or the refusal: 403 (`wrong_role`, `not_yours`),
    /// or 404 where a rider's existence is private. `path_id` is the route's
    /// `{id}` (None on routes without one).
    fn check(who: &Principal, path_id: Option<&str>) -> Result<Self::Caller, ApiError>;
}

/// An authenticated caller that the rule `R` admits.
///
/// Why an extractor: axum runs the extractors in argument order and the body
/// last, so a handler that takes `Allowed<R>` before its `Query`, `Json` or
/// `IdempotencyKey` refuses a caller of the wrong role (403) before it reads
/// them. A check in the handler's body came after them: a bike sending a
/// malformed reservation learnt how its body was wrong (400, 422) instead of
/// that it may not reserve at all.
#[derive(Debug)]
pub struct Allowed<R: Rule>(pub R::Caller);

impl<S: Send + Sync, R: Rule> FromRequestParts<S> for Allowed<R>
where
    AppState: FromRef<S>,
{
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Self::Rejection> {
        let Auth(who) = Auth::from_request_parts(parts, state).await?;
        let params = RawPathParams::from_request_parts(parts, state).await.ok();
        let id = params
            .as_ref()
            .and_then(|p| p.iter().find_map(|(k, v)| (k == "id").then_some(v)));
        R::check(&who, id).map(Self)
    }
}

/// Operators only.
#[derive(Debug)]
pub enum Operators {}

impl Rule for Operators {
    type Caller = ();

    fn check(who: &Principal, _: Option<&str>) -> Result<(), ApiError> {
        match who {
            Principal::Operator => Ok(()),
            _ => Err(ApiError::new(Code::WrongRole, "operators only")),
        }
    }
}

/// Riders and operators, not bikes (reservations, plans, nearby bikes).
#[derive(Debug)]
pub enum RidersAndOperators {}

/// A caller [`RidersAndOperators`] admits, for handlers that tell the two apart.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RiderOrOperator {
    /// This rider.
    Rider(String),
    /// An operator.
    Operator,
}

impl Rule for RidersAndOperators {
    type Caller = RiderOrOperator;

    fn check(who: &Principal, _: Option<&str>) -> Result<RiderOrOperator, ApiError> {
        match who {
            Principal::Rider(r) => Ok(RiderOrOperator::Rider(r.clone())),
            Principal::Operator => Ok(RiderOrOperator::Operator),
            Principal::Bike(_) => Err(ApiError::new(Code::WrongRole, "riders and operators only")),
        }
    }
}

/// The rider themself, on `/v1/riders/me/…`: the rider's id.
#[derive(Debug)]
pub enum RiderSelf {}

impl Rule for RiderSelf {
    type Caller = String;

    fn check(who: &Principal, _: Option<&str>) -> Result<String, ApiError> {
        match who {
            Principal::Rider(r) => Ok(r.clone()),
            _ => Err(ApiError::new(
                Code::WrongRole,
                "riders only (operators use /v1/riders/{id}/…)",
            )),
        }
    }
}

/// The rider the path names, or an operator. Another rider gets the 404 a
/// rider who does not exist gets: riders' existence is private.
#[derive(Debug)]
pub enum TheRiderOrOperators {}

impl Rule for TheRiderOrOperators {
    type Caller = ();

    fn check(who: &Principal, path_id: Option<&str>) -> Result<(), ApiError> {
        match who {
            Principal::Operator => Ok(()),
            Principal::Rider(r) if Some(r.as_str()) == path_id => Ok(()),
            Principal::Rider(_) => Err(ApiError::new(Code::NotFound, "no such rider")),
            Principal::Bike(_) => Err(ApiError::new(Code::WrongRole, "riders and operators only")),
        }
    }
}

/// Any bike (lock reports: which rental is the bike's is checked with the
/// rental, in the store): the bike's id.
#[derive(Debug)]
pub enum Bikes {}

impl Rule for Bikes {
    type Caller = String;

    fn check(who: &Principal, _: Option<&str>) -> Result<String, ApiError> {
        match who {
            Principal::Bike(b) => Ok(b.clone()),
            _ => Err(ApiError::new(Code::WrongRole, "bikes only")),
        }
    }
}

/// The bike the path names, itself: its id.
#[derive(Debug)]
pub enum TheBike {}

impl Rule for TheBike {
    type Caller = String;

    fn check(who: &Principal, path_id: Option<&str>) -> Result<String, ApiError> {
        match who {
            Principal::Bike(b) if Some(b.as_str()) == path_id => Ok(b.clone()),
            Principal::Bike(_) => Err(ApiError::new(Code::NotYours, "a bike acts only for itself")),
            _ => Err(ApiError::new(Code::WrongRole, "bikes only")),
        }
    }
}

/// The bike the path names, or an operator.
#[derive(Debug)]
pub enum TheBikeOrOperators {}

impl Rule for TheBikeOrOperators {
    type Caller = ();

    fn check(who: &Principal, path_id: Option<&str>) -> Result<(), ApiError> {
        match who {
            Principal::Operator => Ok(()),
            Principal::Rider(_) => Err(ApiError::new(
                Code::WrongRole,
                "the bike itself and operators only",
            )),
            bike => TheBike::check(bike, path_id).map(drop),
        }
    }
}

/// The optional `Idempotency-Key` header (1–128 visible ASCII characters).
#[derive(Debug, Clone)]
pub struct IdempotencyKey(pub Option<String>);

impl<S: Send + Sync> FromRequestParts<S> for IdempotencyKey {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, _: &S) -> Result<Self, Self::Rejection> {
        let Some(v) = parts.headers.get("idempotency-key") else {
            return Ok(Self(None));
        };
        let s = v
            .to_str()
            .ok()
            .filter(|s| !s.is_empty() && s.len() <= 128 && s.bytes().all(|b| b.is_ascii_graphic()))
            .ok_or_else(|| {
                ApiError::new(
                    Code::BadRequest,
                    "Idempotency-Key must be 1 to 128 visible ASCII characters",
                )
            })?;
        Ok(Self(Some(s.to_owned())))
    }
}
