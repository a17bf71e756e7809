//! Agents (PPO) and the hand-written dense networks they run on.

pub mod dense;
pub mod ppo;
