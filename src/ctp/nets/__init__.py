"""Backbones: networks that map inputs to outputs and know nothing about noise schedules."""
