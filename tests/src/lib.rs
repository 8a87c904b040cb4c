//! End-to-end tests of sustain live in `tests/tests/`.
