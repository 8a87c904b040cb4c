//! fleet-sim: single rides, the papers' experiments and whole fleets.
fn main() {}
