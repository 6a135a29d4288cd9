"""MDSSB jobs: their parameters, the compute path, the runner, and the dispatchers that
claim jobs from the table (a local process pool, or a Dask cluster)."""
