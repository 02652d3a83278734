"""Offline datasets: episodes in memory, readers and writers, training windows, normalizers."""
