//! End-to-end tests of sustain: one test binary, one module per concern.

mod agent_crash;
mod docs;
mod series_bike;
