//! The `stride` command line.
fn main() {}
