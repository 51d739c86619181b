//! CAQL: approximate Q-learning on the common belief with ABAP coordination, the baselines,
//! and the paper's evaluation protocol.

pub mod decide;
pub mod eval;
pub mod init;
pub mod initial_row;
mod nearest;
pub mod phases;
pub mod policy;
pub mod run;
pub mod train;
