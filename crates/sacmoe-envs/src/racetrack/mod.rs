//! The racetrack HcMDP (SPEC §6.1). So far: the road geometry ([`track`]) and the vehicle
//! ([`vehicle`]); friction contexts, the observation, the environment, the reference driver
//! and rendering follow (issue 4).

pub mod track;
pub mod vehicle;
