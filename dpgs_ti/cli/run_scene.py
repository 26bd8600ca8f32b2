"""Sparse-view surface reconstruction of one scene: photos in, mesh out.

    python tools/run_scene.py                       # the built-in synthetic scene, views 22 25 28, quick preset
    python tools/run_scene.py SCENE_DIR --views 22,25,28 --preset paper --out out/scan24
    python tools/run_scene.py COLMAP_DIR --n-views 10 --init colmap
    python tools/run_scene.py SCENE_DIR --views 22,25,28 --config out/scan24/config.json --out out/again  # replay

Outputs (report.html, mesh.ply, gaussians.ply, metrics.json, previews/, loss_curve.png, config.json,
checkpoint.npz) go to --out (default out/run). Ctrl-C or SIGTERM saves a checkpoint (exit 130 / 143);
--resume continues from it. A folder holding another run's outputs is refused unless --resume or
--overwrite.
"""

import os
import signal
import sys

os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "false")  # the arch line below names the version

from dpgs_ti.run_command import parse_run  # noqa: E402


def on_sigterm(signum, frame):
    """SIGTERM outside training (which checkpoints and raises Interrupted itself): stop as Ctrl-C does."""
    from dpgs_ti.pipeline import Interrupted

    raise Interrupted("terminated (SIGTERM) outside training; this stage leaves no checkpoint", signum)


def main(argv=None):
    args, opts, config = parse_run(argv, description=__doc__)
    from dpgs_ti import arch
    from dpgs_ti.pipeline import Interrupted, run_scene

    print(arch.init(arch=args.arch).describe(), file=sys.stderr, flush=True)
    previous = signal.signal(signal.SIGTERM, on_sigterm)
    try:
        metrics = run_scene(opts, config)
    except Interrupted as stop:
        print(stop, file=sys.stderr)
        return 128 + stop.signum  # 130 after Ctrl-C, 143 after SIGTERM (the shell's convention)
    except (FileNotFoundError, ModuleNotFoundError, ValueError, IndexError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    finally:
        signal.signal(signal.SIGTERM, previous)
    ev = metrics["evaluation"]
    print(f"done: {metrics['iterations']} iterations, {metrics['gaussians']} Gaussians, "
          f"{metrics['timings']['train_s']:.0f} s training, peak memory {metrics['peak_memory_mb']:.0f} MB")
    held = metrics["heldout"]
    print(f"PSNR: training views {sum(metrics['psnr_inputs']) / len(metrics['psnr_inputs']):.2f} dB"
          + (f"; held-out views {held['views']} {held['psnr']:.2f} dB, SSIM {held['ssim']:.3f}" if held else
             "; no held-out views"))
    if ev and ev.get("kind") == "tnt":
        from dpgs_ti.evaluation.tnt import summary_line

        print(summary_line(ev))
    elif ev and ev.get("overall") is not None:
        print(f"DTU Chamfer ({ev['protocol']} culling): accuracy {ev['accuracy']:.3f} mm, completeness "
              f"{ev['completeness']:.3f} mm, overall {ev['overall']:.3f} mm")
    print(f"outputs in {opts.out_dir}: report.html mesh.ply gaussians.ply metrics.json previews/ loss_curve.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
