"""The commands, one module each: ``python -m dpgs_ti.cli.NAME`` or, after ``pip install``, the console
scripts of pyproject.toml (dpgs-run = run_scene, dpgs-eval = eval_scene, dpgs-make-scene = make_scene,
dpgs-benchmark = benchmark, dpgs-remesh = remesh_run). tools/NAME.py runs the same from a checkout."""
