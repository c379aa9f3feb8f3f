"""Closed loops: the IPOPT reference (``reference``) and, later, the batched JAX loop."""
