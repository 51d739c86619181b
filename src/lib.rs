//! caql: coordinated approximate Q-learning for teams of robots navigating under partial
//! observability (Melo & Ribeiro, ICRA 2008), with batched belief tracking.

pub mod error;
pub mod model;
