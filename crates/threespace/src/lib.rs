//! YEI 3-Space 2.x sensors: the binary protocol codec (sans-I/O), the serial driver and
//! the emulator.

pub mod clock;
pub mod codec;
pub mod driver;
pub mod emulator;
pub mod rt;
