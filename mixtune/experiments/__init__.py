"""Reproductions of the thesis's experiments."""
