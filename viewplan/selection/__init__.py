"""Which viewpoints to keep: every method takes the measurability matrix and returns selected
viewpoint indices plus a trace.  Method 1 (greedy area), Method 2 (PSO-weighted greedy on PCA
shape features), Method 3 (simulated annealing), the exact set cover with row-weighting local
search, and the proven lower bounds (LP, Lagrangian).
"""

__all__ = ["greedy", "features", "weighted", "annealing", "setcover", "localsearch", "lagrangian"]
