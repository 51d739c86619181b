//! The navigation model: maps, the single-robot generator, the `.POMDP` reader and the team game.

pub mod import;
pub mod map;
pub mod navigation;
pub mod pomdp;
pub mod team;
