"""The benchmark suite (dpgs_ti.cli.benchmark): suites as data (``suites``), the runs as isolated
run_scene subprocesses on this machine or a Dask cluster (``runner``), and the report
(``report``: results.json, results.md; ``plots``: bar charts)."""
