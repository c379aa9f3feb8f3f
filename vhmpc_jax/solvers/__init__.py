"""MPC solver backends sharing :mod:`vhmpc_jax.problem`."""
