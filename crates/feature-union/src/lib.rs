//! No code: the workspace's entry points depend on this crate so that every build of the
//! workspace (the `apcd` command, the Python extension, the tests) enables the same
//! features on shared dependencies and compiles them once (see its `Cargo.toml`).
#![no_std]
