"""Studies: study files, the engagement table, chunk computation, the run directory, local and Dask runners."""
