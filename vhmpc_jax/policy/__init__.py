"""Gradient-trained horizon policies through the relaxed, differentiable closed loop.

:mod:`~vhmpc_jax.policy.policies` (the relaxed Algorithm 1, an MLP), :mod:`~vhmpc_jax.policy.train`
(objectives, optax training, orbax checkpoints, saved policies),
:mod:`~vhmpc_jax.policy.evaluate` (held-out scores against the rule's NSGA-II front, IPOPT
re-runs), ``python -m vhmpc_jax.policy train|eval``. See docs/policy.md.
"""
