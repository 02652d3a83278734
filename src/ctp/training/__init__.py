"""Training: the four stages (teacher, student, inverse dynamics, critic), checkpoints, resume."""
