"""Training: Algorithm 1 (controller dropout) and Algorithm 2 (standard gradient ascent)."""
