//! fleetd: the fleet back-end.
fn main() {}
