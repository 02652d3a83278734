"""Environments in D4RL's observation layout, the task table and D4RL reference scores."""
