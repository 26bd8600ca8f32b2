"""Command-line scene selection shared by the tools that work on one scene."""

from scenes.load import load_scene
from scenes.motorcycle import load_motorcycle


def add_scene_arguments(parser):
    parser.add_argument("scene", help="scene folder, or 'motorcycle'")
    parser.add_argument("--views", default=None, help="comma-separated view indices, e.g. 22,25,28")
    parser.add_argument("--n-views", type=int, default=None, help="COLMAP scenes: N uniformly spaced views")
    parser.add_argument("--downscale", type=int, default=1, help="integer image downscale factor")


def scene_from_arguments(args):
    """The Scene the arguments of ``add_scene_arguments`` name."""
    if args.scene == "motorcycle":
        return load_motorcycle()
    try:
        views = None if args.views is None else [int(v) for v in args.views.split(",")]
    except ValueError:
        raise ValueError(f"--views expects comma-separated integers, got {args.views!r}") from None
    return load_scene(args.scene, views=views, n_views=args.n_views, downscale=args.downscale)
