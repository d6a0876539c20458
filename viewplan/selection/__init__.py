"""Which viewpoints to keep: every method takes the measurability matrix and returns selected
viewpoint indices plus a trace.  ``greedy`` (area added, the study's Method 1), ``weighted``
(greedy on PSO-weighted PCA shape features, Method 2), ``annealing`` (simulated annealing,
Method 3), ``exact`` (the set cover with row-weighting local search and a MIP), and the proven
lower bounds (LP, Lagrangian); ``partial`` (partial covers of a share of the area: the
coverage-cost curve).
"""

__all__ = ["greedy", "features", "weighted", "annealing", "exact", "localsearch", "lagrangian", "partial"]
