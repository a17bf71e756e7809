//! Classic control environments (Gymnasium dynamics, for comparisons with SB3).
