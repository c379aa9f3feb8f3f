"""NSGA-II tuning of Algorithm 1's (threshold, expanded horizon) over the batched simulator."""
