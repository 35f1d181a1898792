//! The end-to-end tests' own support (the rest is the shared test kit, `imupose-testkit`):
//! the 3-Space emulator behind a pseudo-terminal, driven from the tests, and headless
//! Chromium through chromedriver for the dashboard's browser tests.

pub mod browser;
pub mod pty;
