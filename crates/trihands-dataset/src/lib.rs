//! trihands-dataset (being built).
