//! A small JSON-over-HTTP client for the simulator's operator and riders.
//!
//! Bikes talk through `bike_agent::client::FleetClient`; this is the rest:
//! registering bikes and riders, issuing tokens, driving the manual clock,
//! and the riders' find/reserve/unlock calls.

use serde_json::Value;
use std::time::Duration;

/// An HTTP error answer, kept apart so callers can tell a 409 from a fault.
#[derive(Debug)]
pub struct HttpError {
    /// Status code (0: no answer).
    pub status: u16,
    /// The problem detail or the transport error.
    pub detail: String,
    /// The problem's `code` (fleetd's stable name of the cause, e.g.
    /// `rentals_one_open_per_rider`), what callers branch on; None without
    /// an answer or for a body that is not fleetd's problem+json.
    pub code: Option<String>,
}

impl std::fmt::Display for HttpError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "HTTP {}: {}", self.status, self.detail)
    }
}

impl std::error::Error for HttpError {}

/// The API at `base`, shared by every caller (one connection pool).
#[derive(Debug, Clone)]
pub struct Api {
    http: reqwest::Client,
    /// Base URL, e.g. `http://127.0.0.1:41234`.
    pub base: String,
}

impl Api {
    /// A client for `base`.
    pub fn new(base: &str) -> Self {
        let http = reqwest::Client::builder()
            .timeout(Duration::from_secs(60))
            .pool_max_idle_per_host(64)
            .build()
            .expect("static client settings");
        Self {
            http,
            base: base.trim_end_matches('/').to_string(),
        }
    }

    async fn send(&self, req: reqwest::RequestBuilder) -> Result<Value, HttpError> {
        let res = req.send().await.map_err(|e| HttpError {
            status: 0,
            detail: e.to_string(),
            code: None,
        })?;
        let status = res.status().as_u16();
        let body = res.bytes().await.map_err(|e| HttpError {
            status: 0,
            detail: e.to_string(),
            code: None,
        })?;
        let v: Value = if body.is_empty() {
            Value::Null
        } else {
            serde_json::from_slice(&body)
                .unwrap_or_else(|_| Value::String(String::from_utf8_lossy(&body).into()))
        };
        if !(200..300).contains(&status) {
            let detail = v
                .get("detail")
                .and_then(Value::as_str)
                .map(String::from)
                .unwrap_or_else(|| v.to_string());
            let code = v.get("code").and_then(Value::as_str).map(String::from);
            return Err(HttpError {
                status,
                detail,
                code,
            });
        }
        Ok(v)
    }

    /// GET `path` with a bearer token.
    pub async fn get(&self, token: &str, path: &str) -> Result<Value, HttpError> {
        self.send(
            self.http
                .get(format!("{}{}", self.base, path))
                .bearer_auth(token),
        )
        .await
    }

    /// POST JSON to `path` with a bearer token.
    pub async fn post(&self, token: &str, path: &str, body: &Value) -> Result<Value, HttpError> {
        self.send(
            self.http
                .post(format!("{}{}", self.base, path))
                .bearer_auth(token)
                .json(body),
        )
        .await
    }

    /// POST JSON to `path` with a bearer token and an `Idempotency-Key`
    /// (a retry of a call whose answer was lost returns the first result).
    pub async fn post_idempotent(
        &self,
        token: &str,
        path: &str,
        body: &Value,
        key: &str,
    ) -> Result<Value, HttpError> {
        self.send(
            self.http
                .post(format!("{}{}", self.base, path))
                .bearer_auth(token)
                .header("Idempotency-Key", key)
                .json(body),
        )
        .await
    }

    /// PUT JSON to `path` with a bearer token.
    pub async fn put(&self, token: &str, path: &str, body: &Value) -> Result<Value, HttpError> {
        self.send(
            self.http
                .put(format!("{}{}", self.base, path))
                .bearer_auth(token)
                .json(body),
        )
        .await
    }
}
