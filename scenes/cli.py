"""Command-line scene selection shared by the commands that work on one scene, and the one parser of
every command's --views."""

import argparse

from scenes.load import load_scene
from scenes.motorcycle import load_motorcycle


def parse_views(text: str) -> tuple:
    """"22,25,28" -> (22, 25, 28), as an argparse type (a usage error names the text)."""
    try:
        return tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--views expects comma-separated integers, got {text!r}") from None


def add_scene_arguments(parser):
    parser.add_argument("scene", help="scene folder, or 'motorcycle'")
    parser.add_argument("--views", type=parse_views, default=None, help="comma-separated view indices, e.g. 22,25,28")
    parser.add_argument("--n-views", type=int, default=None, help="COLMAP scenes: N uniformly spaced views")
    parser.add_argument("--downscale", type=int, default=1, help="integer image downscale factor")


def scene_from_arguments(args):
    """The Scene the arguments of ``add_scene_arguments`` name."""
    if args.scene == "motorcycle":
        return load_motorcycle()
    return load_scene(args.scene, views=args.views, n_views=args.n_views, downscale=args.downscale)
