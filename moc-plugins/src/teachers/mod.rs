//! Task-level teachers (ALP-GMM, GoalGAN, InitialGAN, random, fixed, ...).
