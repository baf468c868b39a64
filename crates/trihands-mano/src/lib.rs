//! trihands-mano (being built).
