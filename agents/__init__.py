"""Learned policies (stable-baselines3): training, loading, residual and imitation variants."""
