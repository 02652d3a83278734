"""Offline dataset generators for tasks whose data can be regenerated locally (Maze2D)."""

from ctp.datagen.maze2d import generate_maze2d

__all__ = ["generate_maze2d"]
