//! Integration tests of trihands-policy (one binary to keep link time low on CI).

mod checkpoint_tests;
mod common;
mod egobridge_tests;
mod flow_tests;
mod init_vision_tests;
mod model_tests;
mod siglip_import;
mod stream_tests;
mod train_tests;
