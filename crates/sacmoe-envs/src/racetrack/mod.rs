//! The racetrack HcMDP (SPEC §6.1). So far: the road geometry ([`track`]); the vehicle,
//! friction contexts and the environment follow (issue 4).

pub mod track;
