"""One self-contained report.html per run folder: the metrics table, the loss curve, the error map
(where the scene has DTU ground truth) and the per-view previews.

    write_report(run, metrics) -> Path of the run folder's report.html

The figures are the PNGs run_scene wrote (loss_curve.png, previews/*.png, error_map.png), embedded
as data: URIs, so that the file opens anywhere, offline, and can be mailed on its own.
"""

from __future__ import annotations

import base64
import html
from pathlib import Path

from dpgs_ti.run_folder import RunFolder


def _image(path: Path, alt: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f'<img src="data:image/png;base64,{data}" alt="{html.escape(alt)}">'


def _number(value, digits=3, unit=""):
    if value is None:
        return "—"
    if isinstance(value, float):
        return f"{value:.{digits}f}{unit}"
    return f"{value}{unit}"


def _after_first(metrics: dict) -> float | None:
    """Iterations per second of a run's iterations after its first one (None when unknown)."""
    rate, first = metrics.get("iterations_per_second"), metrics.get("first_iteration_s")
    train = (metrics.get("timings") or {}).get("train_s")
    if not (rate and first and train):
        return None
    done = rate * train
    rest = train - first
    return (done - 1) / rest if done > 1 and rest > 0 else None


def metrics_rows(metrics: dict) -> list[tuple[str, str]]:
    """(label, value) rows of the table, in reading order."""
    init = metrics.get("init") or {}
    thinning = init.get("thinning")
    timings = metrics.get("timings") or {}
    held = metrics.get("heldout")
    psnr_inputs = metrics.get("psnr_inputs") or []
    depth = metrics.get("depth_error_median") or {}
    ev = metrics.get("evaluation")
    mesh = metrics.get("mesh") or {}
    rows = [("scene", metrics.get("scene")), ("views trained on", metrics.get("views")),
            ("iterations", metrics.get("iterations")),
            ("backend", f"{metrics.get('arch')} ({metrics.get('dtype')})"),
            ("initial points", f"{init.get('points')} from {init.get('method')} (asked: {init.get('requested')})"
             + (f"; thinned from {thinning['points_before']} ({thinning['rule']})" if thinning else "")
             + (f"; fell back: {init['fallback_reason']}" if init.get("fallback_reason") else "")),
            ("normal prior", metrics.get("normal_prior")), ("Gaussians at the end", metrics.get("gaussians")),
            ("PSNR, training views (mean)",
             _number(sum(psnr_inputs) / len(psnr_inputs), 2, " dB") if psnr_inputs else "—")]
    if held:
        rows += [("PSNR / SSIM, held-out views " + ", ".join(map(str, held["views"])),
                  f"{_number(held['psnr'], 2, ' dB')} / {_number(held['ssim'], 3)}"
                  + (f" (inside the masks: {_number(held['psnr_masked'], 2, ' dB')})"
                     if held.get("psnr_masked") is not None else ""))]
    else:
        rows += [("PSNR / SSIM, held-out views", "none (the scene has no views beyond those trained on, or is "
                                                  "not in the DTU layout)")]
    rows += [("median relative depth error, start → end", f"{_number(depth.get('start'), 4)} → "
                                                          f"{_number(depth.get('final'), 4)}")]
    if ev and ev.get("kind") == "tnt":
        rows += [(f"Tanks and Temples {ev.get('scene')} at tau {ev.get('tau')} ({ev.get('tau_source')}): "
                  f"precision / recall / F-score", f"{_number(ev.get('precision'), 4)} / {_number(ev.get('recall'), 4)}"
                                                     f" / {_number(ev.get('fscore'), 4)}")]
    elif ev:
        rows += [(f"DTU Chamfer ({ev.get('protocol')} culling): accuracy / completeness / overall",
                  f"{_number(ev.get('accuracy'))} / {_number(ev.get('completeness'))} / "
                  f"{_number(ev.get('overall'))} mm")]
    rows += [("mesh", f"{mesh.get('vertices')} vertices, {mesh.get('faces')} faces"),
             ("training speed", _number(metrics.get("iterations_per_second"), 2, " it/s")
              + (f" ({_after_first(metrics):.2f} it/s after the first iteration, which compiled the kernels "
                 f"in {metrics['first_iteration_s']:.0f} s)" if _after_first(metrics) else "")),
             ("seconds per stage", ", ".join(f"{k[:-2] if k.endswith('_s') else k} {v:.0f}"
                                             for k, v in timings.items())),
             ("peak memory", _number(metrics.get("peak_memory_mb"), 0, " MB"))]
    return [(label, "—" if value is None else str(value)) for label, value in rows]


def write_report(run: RunFolder, metrics: dict) -> Path:
    """Write the run folder's report.html from ``metrics`` (metrics.json's content) and its figures."""
    table = "\n".join(f"<tr><th>{html.escape(label)}</th><td>{html.escape(value)}</td></tr>"
                      for label, value in metrics_rows(metrics))
    parts = [f"<h1>dpgs-ti run: {html.escape(Path(str(metrics.get('scene'))).name)}</h1>",
             f"<table>{table}</table>"]
    if run.loss_curve.is_file():
        parts += ["<h2>Loss terms and PSNR</h2>", _image(run.loss_curve, "loss curve")]
    if run.error_map.is_file():
        parts += ["<h2>Error map (DTU evaluation, seen from above)</h2>",
                  "<p>Left: evaluated mesh samples coloured by their distance to the ground truth (accuracy). "
                  "Right: ground-truth points coloured by their distance to the mesh (completeness).</p>",
                  _image(run.error_map, "error map")]
    previews = sorted(run.previews.glob("*.png"))
    if previews:
        parts += ["<h2>Views trained on</h2>",
                  "<p>Photo, render, depth (white where the rendered alpha is at most 0.5: no surface), normal, "
                  "and the masks of the depth supervision.</p>"]
        parts += [_image(p, p.stem) for p in previews]
    style = ("body{font-family:sans-serif;max-width:1300px;margin:2em auto;color:#222}"
             "table{border-collapse:collapse}th,td{border:1px solid #ccc;padding:4px 8px;text-align:left;"
             "vertical-align:top}th{background:#f4f4f4;font-weight:normal}img{max-width:100%;display:block;"
             "margin:1em 0}")
    page = (f'<!DOCTYPE html>\n<html><head><meta charset="utf-8"><title>dpgs-ti report</title>'
            f"<style>{style}</style></head><body>\n" + "\n".join(parts) + "\n</body></html>\n")
    run.report.write_text(page, encoding="utf-8")
    return run.report
