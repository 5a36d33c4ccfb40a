//! Physical models shared by the truth simulator, the sensor emulators and the filters.
//! Nothing here knows about the bus, the clock or a file.

pub mod atmosphere;
pub mod geodesy;
pub mod ground;
pub mod magnetic;
pub mod quadrotor;
pub mod rotation;
