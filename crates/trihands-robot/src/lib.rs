//! trihands-robot (being built).
