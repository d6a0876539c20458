"""Prefect tasks: read inputs from Zarr, call one core function, write outputs with lineage.

The only module tree with @task decorators.  Tasks exchange small artifact
references, never arrays.
"""
