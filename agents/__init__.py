"""Learned policies: MAPPO/IPPO (TorchRL), PPO/SAC (stable-baselines3), PPO (RLlib), DAgger.

Training, loading (allow-list readers), residual and imitation variants.
"""
