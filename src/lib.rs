//! caql: coordinated approximate Q-learning for teams of robots navigating under partial
//! observability (Melo & Ribeiro, ICRA 2008), with batched belief tracking.

pub mod abap;
pub mod backend;
pub mod belief;
pub mod checkpoint;
pub mod config;
pub mod cpu_time;
pub mod error;
pub mod experiment;
pub mod footprint;
pub mod kernels;
pub mod learn;
pub mod model;
pub mod picture;
pub mod planning;
pub mod prefetch;
pub mod rng;
pub mod runs;
pub mod scenario;
pub mod scratch;
pub mod temp_file;
pub mod trace;
