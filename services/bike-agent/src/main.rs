//! bike-agent: the on-bike controller runtime and sync client.
fn main() {}
