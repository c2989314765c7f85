"""Worlds the learning rule can live in."""
