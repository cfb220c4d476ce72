"""Downstream learners (SAC, later PPO and SQIL), replay buffers, evaluation and transfer."""
