"""One thin module per paper figure/table; ``reproduce_paper`` runs them all."""
