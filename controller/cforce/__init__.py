"""Repulsive C-Forces (paper §III): F_RS and the moving-obstacle variants."""
