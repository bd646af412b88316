//! The racetrack HcMDP (design §6.1): the road geometry ([`track`]), the vehicle ([`vehicle`]),
//! the named friction contexts ([`regions`]), the occupancy grid ([`grid`]), the environment
//! ([`env`]) and the reference driver ([`driver`]).

pub mod driver;
pub mod env;
pub mod grid;
pub mod regions;
pub mod track;
pub mod vehicle;

pub use env::{Racetrack, TrackId};
