//! Runnable examples of trihands; see the files next to this one and run them with
//! `cargo run -p trihands-examples --example <name>`.
