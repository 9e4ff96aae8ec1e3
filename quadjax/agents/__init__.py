"""Learners: the training configuration (`config`), Soft Actor-Critic (`sac`), refinement
through the differentiable simulator (`refine`) and distillation into one student (`distill`)."""
