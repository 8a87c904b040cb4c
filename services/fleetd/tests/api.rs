//! fleetd's integration tests: a real server on an ephemeral port, real HTTP,
//! real SQLite files and a real PostgreSQL (`DATABASE_URL_PG`, default
//! `postgres://postgres@127.0.0.1:5432/test`; each test gets a fresh database
//! that it drops at the end). No mocks.

mod api {
    pub mod common;

    mod bad_input;
    mod compose;
    mod concurrency;
    mod dashboard;
    mod gbfs;
    mod lifecycle;
    mod openapi;
    mod plans;
    mod replicas;
    mod roles;
    mod series;
    mod storage_scale;
}
