//! Empty: the crate exists for its build-dependency's features (see Cargo.toml).
fn main() {}
