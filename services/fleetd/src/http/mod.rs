//! The HTTP API: one module per resource, each with its own `router()`, and
//! the middleware every request passes (metrics, problem+json for every error
//! status, body limit, timeout, panic catching, tracing).

pub mod bikes;
pub mod error;
pub mod extract;
pub mod fleet;
pub mod ops;
pub mod planner;
pub mod plans;
pub mod registration;
pub mod rentals;
pub mod riders;
pub mod tokens;
pub mod views;

use std::time::Instant;

use axum::Router;
use axum::extract::{DefaultBodyLimit, MatchedPath, Request, State};
use axum::http::{StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::timeout::TimeoutLayer;
use tower_http::trace::TraceLayer;

use crate::AppState;
use error::{ApiError, Code, PROBLEM_JSON};

/// The full router with its middleware.
pub fn router(state: AppState) -> Router {
    let timeout = state.config.request_timeout;
    let body_limit = state.config.max_body_bytes;
    Router::new()
        .merge(ops::router())
        .merge(tokens::router())
        .merge(riders::router())
        .merge(bikes::router())
        .merge(rentals::router())
        .merge(fleet::router())
        .merge(plans::router())
        .merge(crate::gbfs::router())
        .merge(crate::dashboard::router())
        .fallback(|| async { ApiError::new(Code::NotFound, "no such resource") })
        .method_not_allowed_fallback(|| async { ApiError::from(Code::MethodNotAllowed) })
        .layer(DefaultBodyLimit::max(body_limit))
        .layer(TimeoutLayer::with_status_code(
            StatusCode::SERVICE_UNAVAILABLE,
            timeout,
        ))
        .layer(middleware::from_fn(problem_for_bare_errors))
        .layer(middleware::from_fn(no_sniffing))
        .layer(middleware::from_fn_with_state(state.clone(), date_by_clock))
        .layer(middleware::from_fn_with_state(
            state.clone(),
            record_metrics,
        ))
        .layer(middleware::from_fn_with_state(state.clone(), count_writes))
        .layer(CatchPanicLayer::custom(|_| {
            ApiError::new(Code::Internal, "a handler panicked").into_response()
        }))
        .layer(TraceLayer::new_for_http())
        .with_state(state)
}

/// The method as a metrics label, from a fixed set. The server accepts any
/// token as a method, so the raw method was a label anyone could mint:
/// `XYZ0001 /healthz`, `XYZ0002 …` each added series to `/metrics` for good.
fn method_label(m: &axum::http::Method) -> &'static str {
    use axum::http::Method;
    match *m {
        Method::GET => "GET",
        Method::HEAD => "HEAD",
        Method::POST => "POST",
        Method::PUT => "PUT",
        Method::PATCH => "PATCH",
        Method::DELETE => "DELETE",
        Method::OPTIONS => "OPTIONS",
        _ => "other",
    }
}

/// `X-Content-Type-Options: nosniff` on every answer: error bodies repeat
/// what the client sent, and no browser may read one as HTML.
async fn no_sniffing(req: Request, next: Next) -> Response {
    let mut res = next.run(req).await;
    res.headers_mut()
        .entry(header::X_CONTENT_TYPE_OPTIONS)
        .or_insert(axum::http::HeaderValue::from_static("nosniff"));
    res
}

/// `Date` by fleetd's own clock, not the machine's (which hyper would add):
/// bikes learn the server's time from this header and stamp their lock
/// reports with it (`ended_at`), which fleetd checks against its clock. Under
/// `CLOCK=manual` the two differ, and a real bike's report was refused (422)
/// and dropped as being from the future or too old. With the system clock
/// nothing changes but who writes the header.
async fn date_by_clock(State(state): State<AppState>, req: Request, next: Next) -> Response {
    let mut res = next.run(req).await;
    let date = state
        .clock
        .now()
        .format("%a, %d %b %Y %H:%M:%S GMT")
        .to_string();
    if let Ok(v) = axum::http::HeaderValue::from_str(&date) {
        res.headers_mut().insert(header::DATE, v);
    }
    res
}

/// Any error response that is not problem+json yet (a timeout, a framework
/// rejection) becomes one, so clients parse one error shape.
async fn problem_for_bare_errors(req: Request, next: Next) -> Response {
    let res = next.run(req).await;
    let status = res.status();
    let is_problem = res
        .headers()
        .get(header::CONTENT_TYPE)
        .is_some_and(|v| v.as_bytes().starts_with(PROBLEM_JSON.as_bytes()));
    if (status.is_client_error() || status.is_server_error()) && !is_problem {
        return ApiError::from_status(status).into_response();
    }
    res
}

/// After every answered request that may have written (any method but GET,
/// HEAD and OPTIONS, whatever its status: counting a refused one costs a
/// rebuild, missing a write would serve a stale view), move the write
/// generation that the rendered-feed caches compare (`gbfs::cache`).
///
/// The count is taken when the request's future ends, whichever way: an
/// answer, a panic unwinding past this layer, or a client that went away and
/// had the future dropped after its transaction committed.
async fn count_writes(State(state): State<AppState>, req: Request, next: Next) -> Response {
    use axum::http::Method;
    /// Notes a possible write when dropped.
    struct OnDrop(AppState);
    impl Drop for OnDrop {
        fn drop(&mut self) {
            self.0.note_write();
        }
    }
    let safe = matches!(*req.method(), Method::GET | Method::HEAD | Method::OPTIONS);
    let _noted = (!safe).then(|| OnDrop(state));
    next.run(req).await
}

/// Count requests and latencies by matched route (not raw path: ids would
/// make the label set unbounded).
async fn record_metrics(State(state): State<AppState>, req: Request, next: Next) -> Response {
    let started = Instant::now();
    let method = method_label(req.method());
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map(|p| p.as_str().to_owned())
        .unwrap_or_else(|| "unmatched".to_owned());
    let res = next.run(req).await;
    state.metrics.observe(
        method,
        &route,
        res.status().as_u16(),
        started.elapsed().as_secs_f64(),
    );
    res
}
