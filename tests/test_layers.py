"""The import direction: every module of the packages dpgs_ti, fields and scenes has a layer (LAYERS,
lowest first) and imports only modules of its own layer or a lower one, never tools/ or tests/
(scripts and tests sit on top of the packages). The scripts of tools/ import the packages' modules
of the table only: not tests/, not each other. Module-level and function-local imports count
alike: both run. A new module joins the table where its imports put it."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("dpgs_ti", "fields", "scenes")
OUTSIDE = ("tools", "tests")  # what no package module nor script may import

LAYERS = (
    ("core types", ("dpgs_ti", "dpgs_ti.arch", "dpgs_ti.balance", "dpgs_ti.camera", "dpgs_ti.config", "dpgs_ti.config.evaluation",
                    "dpgs_ti.config.init", "dpgs_ti.config.mvs", "dpgs_ti.config.paper", "dpgs_ti.config.presets",
                    "dpgs_ti.config.prior", "dpgs_ti.config.raster", "dpgs_ti.config.run", "dpgs_ti.config.scene",
                    "dpgs_ti.config.settings", "dpgs_ti.config.train", "dpgs_ti.config.tsdf", "dpgs_ti.rotations",
                    "dpgs_ti.io", "dpgs_ti.io.checkpoint", "dpgs_ti.io.ply")),
    ("fields", ("fields", "fields.frame", "fields.gaussians", "fields.transfer", "fields.zeroing")),
    ("scenes", ("scenes", "scenes.assemble", "scenes.cli", "scenes.colmap", "scenes.dtu", "scenes.imageio",
                "scenes.init_points", "scenes.load", "scenes.motorcycle", "scenes.normal_prior_files", "scenes.scene",
                "scenes.synthetic", "scenes.synthetic.catalogue", "scenes.synthetic.degrade",
                "scenes.synthetic.groundtruth", "scenes.synthetic.raster", "scenes.synthetic.rig",
                "scenes.synthetic.texture", "scenes.synthetic.views", "scenes.synthetic.write_dtu",
                "scenes.synthetic.write_tnt")),
    ("render", ("dpgs_ti.render", "dpgs_ti.render.binning", "dpgs_ti.render.blend", "dpgs_ti.render.blend_rows",
                "dpgs_ti.render.project")),
    # the normal priors' estimators: PatchMatch and the learned model
    ("mvs", ("dpgs_ti.mvs", "dpgs_ti.mvs.confidence", "dpgs_ti.mvs.edges",
             "dpgs_ti.mvs.fusion", "dpgs_ti.mvs.geometry", "dpgs_ti.mvs.neighbours", "dpgs_ti.mvs.patchmatch",
             "dpgs_ti.mvs.propagation", "dpgs_ti.mvs.view_priors", "dpgs_ti.normal_model")),
    ("losses", ("dpgs_ti.losses", "dpgs_ti.losses.geometric", "dpgs_ti.losses.l1", "dpgs_ti.losses.pgsr_multiview",
                "dpgs_ti.losses.photometric", "dpgs_ti.losses.scale_flattening")),
    ("train", ("dpgs_ti.train", "dpgs_ti.densify", "dpgs_ti.optim", "dpgs_ti.resolution")),
    ("mesh", ("dpgs_ti.mesh",)),
    ("evaluation", ("dpgs_ti.evaluation", "dpgs_ti.evaluation.culling", "dpgs_ti.evaluation.dtu",
                    "dpgs_ti.evaluation.tnt", "dpgs_ti.evaluation.views")),
    ("run", ("dpgs_ti.pipeline", "dpgs_ti.eta", "dpgs_ti.preflight", "dpgs_ti.provenance", "dpgs_ti.remesh",
             "dpgs_ti.report", "dpgs_ti.error_map", "dpgs_ti.run_command", "dpgs_ti.run_folder")),
    ("benchmark", ("dpgs_ti.benchmark", "dpgs_ti.benchmark.criteria", "dpgs_ti.benchmark.plots",
                   "dpgs_ti.benchmark.report", "dpgs_ti.benchmark.runner", "dpgs_ti.benchmark.suites", "dpgs_ti.benchmark.tnt")),
    ("cli", ("dpgs_ti.cli", "dpgs_ti.cli.benchmark", "dpgs_ti.cli.eval_scene",
             "dpgs_ti.cli.ladder_criteria", "dpgs_ti.cli.make_scene", "dpgs_ti.cli.remesh_run", "dpgs_ti.cli.run_scene")),
    # test and benchmark support, for tests/ and tools/: on top, so that no module of a run imports it
    ("testing", ("dpgs_ti.testing", "dpgs_ti.testing.analytic", "dpgs_ti.testing.depth_maps",
                 "dpgs_ti.testing.gaussian_scenes", "dpgs_ti.testing.init_quality", "dpgs_ti.testing.pair_counts",
                 "dpgs_ti.testing.reference_render", "dpgs_ti.testing.timing")),
)
LAYER_OF = {module: rank for rank, (_, modules) in enumerate(LAYERS) for module in modules}


def package_sources() -> dict:
    """{dotted module name: (source text, is a package's __init__)} of every .py file of PACKAGES."""
    sources = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            is_package = parts[-1] == "__init__"
            sources[".".join(parts[:-1] if is_package else parts)] = (path.read_text(), is_package)
    return sources


def script_sources() -> dict:
    """{"tools.<name>": (source text, False)} of every script of tools/: above every layer."""
    return {f"tools.{path.stem}": (path.read_text(), False) for path in sorted((ROOT / "tools").glob("*.py"))}


def imported_modules(name: str, source: str, is_package: bool, known) -> set:
    """The modules importing ``name`` runs, wherever its import statements stand: each module named
    (``from a.b import c`` names a.b.c where that is a module of ``known``, else a.b) and the packages
    above it, whose __init__ runs first."""
    named = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            named.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: from the module's own package up
                here = name.split(".") if is_package else name.split(".")[:-1]
                base = ".".join(here[:len(here) - node.level + 1] + ([node.module] if node.module else []))
            else:
                base = node.module
            submodules = {f"{base}.{alias.name}" for alias in node.names} & set(known)
            named.update(submodules or {base})
    parts = [module.split(".") for module in named]
    return {".".join(p[:i]) for p in parts for i in range(1, len(p) + 1)}


def back_arrows(sources: dict) -> list:
    """(importer, imported, why) for every import of a higher layer, of a module missing from LAYERS,
    or of tools/tests. An importer missing from LAYERS (a script) sits above every layer."""
    found = []
    for name, (source, is_package) in sorted(sources.items()):
        for target in sorted(imported_modules(name, source, is_package, LAYER_OF)):
            top = target.split(".")[0]
            if top in OUTSIDE:
                found.append((name, target, "no package module or script imports tools/ or tests/"))
            elif top in PACKAGES and target not in LAYER_OF:
                found.append((name, target, "no module of the table"))
            elif top in PACKAGES and LAYER_OF[target] > LAYER_OF.get(name, len(LAYERS)):
                found.append((name, target, f"{LAYERS[LAYER_OF[name]][0]} imports {LAYERS[LAYER_OF[target]][0]}"))
    return found


def test_every_module_has_exactly_one_layer():
    listed = [module for _, modules in LAYERS for module in modules]
    assert len(listed) == len(set(listed)), sorted(m for m in listed if listed.count(m) > 1)
    modules = set(package_sources())
    assert sorted(modules - set(listed)) == [], "modules without a layer"
    assert sorted(set(listed) - modules) == [], "table entries that are no module"


def test_imports_run_down_the_layers_only():
    arrows = back_arrows(package_sources())
    assert arrows == [], "\n".join(f"{importer} -> {imported}: {why}" for importer, imported, why in arrows)


def test_scripts_import_the_packages_only():
    arrows = back_arrows(script_sources())
    assert arrows == [], "\n".join(f"{importer} -> {imported}: {why}" for importer, imported, why in arrows)


def test_a_back_arrow_is_found_at_module_level_in_a_function_and_relative():
    camera = ("from dpgs_ti.pipeline import run_scene\n"
              "def f():\n    import tools.run_scene\n    from .benchmark import runner\n")
    assert back_arrows({"dpgs_ti.camera": (camera, False)}) == [
        ("dpgs_ti.camera", "dpgs_ti.benchmark", "core types imports benchmark"),
        ("dpgs_ti.camera", "dpgs_ti.benchmark.runner", "core types imports benchmark"),
        ("dpgs_ti.camera", "dpgs_ti.pipeline", "core types imports run"),
        ("dpgs_ti.camera", "tools", "no package module or script imports tools/ or tests/"),
        ("dpgs_ti.camera", "tools.run_scene", "no package module or script imports tools/ or tests/")]
    # a name imported from a module is that module; a package's own import of its parts is fine
    assert back_arrows({"fields.frame": ("from scenes.scene import Scene\n", False),
                        "dpgs_ti.mvs": ("from .view_priors import ViewPriors\n", True)}) == [
        ("fields.frame", "scenes", "fields imports scenes"), ("fields.frame", "scenes.scene", "fields imports scenes")]
    # a script may import any module of the table, but neither tests nor another script
    script = "from dpgs_ti.pipeline import run_scene\nfrom tests.reference_render import render_ref\nimport tools.run_scene\n"
    why = "no package module or script imports tools/ or tests/"
    assert back_arrows({"tools.bench_render": (script, False)}) == [
        ("tools.bench_render", "tests", why), ("tools.bench_render", "tests.reference_render", why),
        ("tools.bench_render", "tools", why), ("tools.bench_render", "tools.run_scene", why)]
