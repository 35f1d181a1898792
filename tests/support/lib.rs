//! The end-to-end tests' own support (the rest is the shared test kit, `imupose-testkit`):
//! the 3-Space emulator behind a pseudo-terminal, driven from the tests.

pub mod pty;
