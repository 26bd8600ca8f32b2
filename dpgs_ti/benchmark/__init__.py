"""The benchmark suite (tools/benchmark.py): suites as data (``suites``), the runs as isolated
``tools/run_scene.py`` subprocesses on this machine or a Dask cluster (``runner``), and the report
(``report``: results.json, results.md; ``plots``: bar charts)."""
