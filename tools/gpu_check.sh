#!/usr/bin/env bash
# The checks for the first machine with a GPU, as one script: install the project, run the
# renderer/training tests on CUDA, then the rasterizer and training benchmarks, their JSON into OUT.
#
#   bash tools/gpu_check.sh [--dry-run] [--wheels DIR] OUT
#
# --wheels DIR  install the dependencies from wheels in DIR (a machine without network), else they
#               must be installed already; the project is imported from the checkout (PYTHONPATH), not installed.
# --dry-run     the same steps on the CPU at smoke-test sizes (tests/test_gpu_check.py runs it, so the
#               script cannot rot): a subset of the tests, bench_render's tiny config, bench_train at
#               the small preset for one timed iteration.
# OUT gets: tests.log, tests.xml, bench_render.json, bench_train_<preset>.json, summary.json (at most
# 8 files, as the device tool brings back). Scenes and caches go to ${TMPDIR:-/tmp}/dpgs_gpu_check.
set -euo pipefail
cd "$(dirname "$0")/.."

dry_run=0
wheels=""
while [ $# -gt 1 ]; do
  case "$1" in
    --dry-run) dry_run=1; shift ;;
    --wheels) wheels="$2"; shift 2 ;;
    *) echo "error: unknown option $1 (usage: tools/gpu_check.sh [--dry-run] [--wheels DIR] OUT)" >&2; exit 2 ;;
  esac
done
if [ $# -ne 1 ] || [ "${1#-}" != "$1" ]; then
  echo "error: give the output folder last (usage: tools/gpu_check.sh [--dry-run] [--wheels DIR] OUT)" >&2
  exit 2
fi
out="$1"
mkdir -p "$out"
work="${TMPDIR:-/tmp}/dpgs_gpu_check"
mkdir -p "$work"

if [ "$dry_run" = 1 ]; then
  arch=cpu
  tests=(tests/test_binning.py -k "device_sort")
  render_args=(--configs tiny --runs 1 --variants auto)  # one renderer: each compiles for minutes
  presets=(small)
  train_args=(--runs 1 --gaussians 2000)
else
  arch=cuda
  tests=(tests/test_render_forward.py tests/test_render_grad.py tests/test_render_rows.py tests/test_binning.py
         tests/test_confidence.py tests/test_propagation.py tests/test_losses.py tests/test_train.py)
  render_args=(--configs a,b --runs 7 --variants pixels/snug,pixels/rect)
  presets=(quick paper)
  train_args=(--runs 20)
fi

echo "== install" >&2
if [ -n "$wheels" ]; then
  python -m pip install -q --no-index --find-links "$wheels" taichi numpy scipy opencv-python-headless trimesh \
    scikit-image pycolmap matplotlib tqdm pytest
fi
# the checkout itself is imported from here, not installed: an editable install needs a build
# backend (setuptools, and wheel for older pips) that an offline machine may lack
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
export DPGS_ARCH="$arch" DPGS_TEST_ARCH="$arch" PYTHONUNBUFFERED=1

echo "== tests on $arch" >&2
status=0
python -m pytest "${tests[@]}" -q -p no:cacheprovider --junitxml "$out/tests.xml" >"$out/tests.log" 2>&1 || status=$?
tail -n 3 "$out/tests.log" >&2

echo "== bench_render" >&2
python tools/bench_render.py --arch "$arch" --json "${render_args[@]}" | tail -n 1 >"$out/bench_render.json"
for preset in "${presets[@]}"; do
  echo "== bench_train --preset $preset" >&2
  python tools/bench_train.py --arch "$arch" --preset "$preset" --json --kernel-times --scene-dir "$work/scenes" \
    "${train_args[@]}" \
    | tail -n 1 >"$out/bench_train_$preset.json"
done

python - "$out" "$status" "$arch" "$dry_run" <<'PY'
import json, pathlib, sys
out, status, arch, dry = pathlib.Path(sys.argv[1]), int(sys.argv[2]), sys.argv[3], sys.argv[4] == "1"
summary = {"arch": arch, "dry_run": dry, "tests_exit_code": status,
           "bench_render": json.loads((out / "bench_render.json").read_text()),
           "bench_train": {p.stem.removeprefix("bench_train_"): json.loads(p.read_text())
                           for p in sorted(out.glob("bench_train_*.json"))}}
(out / "summary.json").write_text(json.dumps(summary, indent=2))
for r in summary["bench_render"]["configs"]:
    print(f"{r['name']} {r['variant']}: {r['forward_ms']:.1f} + {r['backward_ms']:.1f} ms", file=sys.stderr)
for p, r in summary["bench_train"].items():
    print(f"bench_train {p}: {r['iteration_ms']:.1f} ms/iteration, {r['gaussians']} Gaussians", file=sys.stderr)
PY
exit "$status"
