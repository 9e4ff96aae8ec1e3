"""Soft Actor-Critic: losses and replay buffer (`losses`) and the jitted trainer (`trainer`)."""
