//! trihands-policy (being built).
