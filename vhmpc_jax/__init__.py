"""vhmpc_jax: variable-horizon model predictive control for differential-drive robots.

The reference stack (CasADi + IPOPT) lives in :mod:`vhmpc_jax.solvers.ipopt` and
:mod:`vhmpc_jax.loop.reference`; the shared problem definition in :mod:`vhmpc_jax.problem`,
Algorithm 1 in :mod:`vhmpc_jax.horizon`, metrics in :mod:`vhmpc_jax.metrics`.
"""

__version__ = "0.1.0"
