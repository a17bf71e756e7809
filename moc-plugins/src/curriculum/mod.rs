//! MOC curriculum modules (initial-state, subgoal, reward-shaping, abstract-memory).
