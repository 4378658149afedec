"""Reproductions of the seed's experiments."""
