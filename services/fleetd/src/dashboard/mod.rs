//! The operator dashboard at `/dashboard`: placeholder until the page lands.

use axum::Router;

use crate::AppState;

/// Routes.
pub fn router() -> Router<AppState> {
    Router::new()
}
