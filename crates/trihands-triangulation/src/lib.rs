//! trihands-triangulation (being built).
