"""Sweeps: many independent campaigns mapped over a Dask cluster (local or remote)."""
