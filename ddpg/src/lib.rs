//! DDPG.
