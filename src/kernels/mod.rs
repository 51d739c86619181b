//! The CPU twins of the WGSL kernels in `shaders/`, one module per kernel and of the same
//! name, working on the same flat buffers (`layout`). They are written from the kernels'
//! specification, not from the sparse CPU backend, and share no code with the GPU path: the
//! GPU backend is tested against them kernel by kernel, and they against the sparse backend.

pub mod layout;

pub mod belief_key;
pub mod belief_normalise;
pub mod belief_predict;
pub mod belief_reset;
pub mod q_values;
pub mod theta_update;
pub mod virtual_game;
