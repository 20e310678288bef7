"""Model-based training (Algorithm 1), PPO (Algorithm 2) and evaluation; submodules are imported on demand."""
