"""Studies: study files, the engagement table, chunk computation, the run directory, local and Dask runners.

Modules, lower first: ``schema`` (the parameter table), ``dists``
(distributions), ``spec`` (the parsed :class:`~jaxguide.study.spec.Study`),
``table`` (the engagement table and parameter pytrees), ``parse``
(study files), ``toml_io`` (writing studies back), ``chunks`` (one compiled
chunk), ``rundir`` (the run directory), ``dask_runner`` (chunks on a cluster),
``runner`` (:func:`~jaxguide.study.runner.run_plan`).
"""
