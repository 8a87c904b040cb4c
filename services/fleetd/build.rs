//! `sqlx::migrate!` embeds the migration files at compile time, but cargo does
//! not know they are inputs: without this a migration added to an already
//! built tree was silently left out of the binary (sqlx's documented fix).
fn main() {
    println!("cargo:rerun-if-changed=../../migrations");
}
