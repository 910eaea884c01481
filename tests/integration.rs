//! One integration-test binary: each `test_<topic>.rs` under tests/integration_tests/.
mod integration_tests;
