//! Extractors that turn every rejection into an [`ApiError`] (so a client
//! always gets problem+json) and authenticate the caller.

use axum::extract::rejection::{JsonRejection, PathRejection, QueryRejection};
use axum::extract::{FromRef, FromRequest, FromRequestParts, Request};
use axum::http::StatusCode;
use axum::http::request::Parts;
use serde::de::DeserializeOwned;

use super::error::ApiError;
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
            Err(JsonRejection::MissingJsonContentType(_)) => Err(ApiError::UnsupportedMediaType(
                "the body must be sent with Content-Type: application/json".into(),
            )),
            Err(JsonRejection::JsonDataError(e)) => Err(ApiError::BadRequest(format!(
                "the body does not match the schema: {}",
                e.body_text()
            ))),
            Err(JsonRejection::JsonSyntaxError(e)) => Err(ApiError::BadRequest(format!(
                "the body is not valid JSON: {}",
                e.body_text()
            ))),
            Err(e) if e.status() == StatusCode::PAYLOAD_TOO_LARGE => Err(
                ApiError::PayloadTooLarge("the body is larger than the limit".into()),
            ),
            Err(e) => Err(ApiError::BadRequest(e.body_text())),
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
            .map_err(|e: QueryRejection| ApiError::BadRequest(e.body_text()))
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
            .map_err(|e: PathRejection| ApiError::BadRequest(e.body_text()))
    }
}

/// The authenticated caller (`Authorization: Bearer <token>`).
#[derive(Debug, Clone)]
pub struct Auth(pub Principal);

impl<S: Send + Sync> FromRequestParts<S> for Auth
where
    AppState: FromRef<S>,
{
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Self::Rejection> {
        let app = AppState::from_ref(state);
        let token = bearer(parts).ok_or_else(|| {
            ApiError::Unauthorized("send a token: Authorization: Bearer <token>".into())
        })?;
        match authenticate(&app.store, &token).await? {
            Ok(p) => Ok(Self(p)),
            Err(Refused::Unknown) => Err(ApiError::Unauthorized("unknown token".into())),
            Err(Refused::Revoked) => Err(ApiError::Unauthorized("the token was revoked".into())),
            Err(Refused::Expired) => Err(ApiError::Unauthorized("the token expired".into())),
        }
    }
}

/// The bearer token of a request: from `Authorization`, or (for the
/// dashboard, which a browser opens by URL) a `token` query parameter.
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
        match self.0 {
            Principal::Operator => Ok(()),
            _ => Err(ApiError::Forbidden("operators only".into())),
        }
    }

    /// The bike itself (or an operator).
    pub fn bike_or_operator(&self, bike_id: &str) -> Result<(), ApiError> {
        match &self.0 {
            Principal::Operator => Ok(()),
            Principal::Bike(b) if b == bike_id => Ok(()),
            Principal::Bike(_) => Err(ApiError::Forbidden("a bike acts only for itself".into())),
            Principal::Rider(_) => Err(ApiError::Forbidden("bikes only".into())),
        }
    }

    /// Only the bike itself.
    pub fn bike(&self, bike_id: &str) -> Result<(), ApiError> {
        match &self.0 {
            Principal::Bike(b) if b == bike_id => Ok(()),
            Principal::Bike(_) => Err(ApiError::Forbidden("a bike acts only for itself".into())),
            _ => Err(ApiError::Forbidden("bikes only".into())),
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
                ApiError::BadRequest(
                    "Idempotency-Key must be 1 to 128 visible ASCII characters".into(),
                )
            })?;
        Ok(Self(Some(s.to_owned())))
    }
}
