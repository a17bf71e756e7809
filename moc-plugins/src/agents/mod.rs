//! Agents (PPO).
