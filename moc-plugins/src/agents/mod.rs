//! Agents (PPO).

pub mod ppo;
