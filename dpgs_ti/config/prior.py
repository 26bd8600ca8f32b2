"""Normal priors: how prior files are read (scenes/normal_prior_files.py) [data §3] and how a learned estimator
exported to ONNX is fed and read (dpgs_ti/normal_model.py)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class NormalPriorConfig:
    """How normal-prior files are read and checked (scenes/normal_prior_files.py) [data §3]."""

    frame: str = "camera"  # "camera" or "world": the frame the stored vectors are expressed in
    # Axes of the stored vectors in terms of ours (OpenCV: x right, y down, z forward):
    # "opencv" = "+x+y+z"; "opengl" = "+x-y-z" (x right, y up, z towards the viewer, as most
    # normal-map PNGs store them; Omnidata's own axes differ, see NORMAL_MODEL_PRESETS); or any
    # signed permutation such as "+x-y-z".
    axes: str = "opencv"
    # Allowed | |n| - 1 | per pixel. Float files: float16 storage rounds to ~5e-4. 8-bit PNG: each
    # channel is off by up to 1/255 after mapping to [-1, 1], so |n| is off by up to sqrt(3)/255.
    unit_tolerance_float: float = 1e-3
    unit_tolerance_8bit: float = 0.02
    unit_tolerance_16bit: float = 1e-3


@dataclass(frozen=True)
class NormalModelConfig:
    """How a normal estimator exported to ONNX is fed and read (dpgs_ti/normal_model.py).

    In: the view's RGB image in [0, 1] is resized to ``input_size`` ("stretch": exactly; "fit":
    keeping its aspect ratio, inside it), padded (centred, with ``pad_rgb``) to input_size and to a
    multiple of ``pad_multiple``, put in ``channel_order``, mapped to (x * scale - mean) / std and
    laid out as ``layout`` with a batch of 1. With ``intrinsics_input`` a second input receives the
    (1, 3, 3) camera matrix of that network image. Out: output ``output_index`` (``output_layout``)
    holds the normal in its first three channels, in ``output_range``, with axes ``axes`` in the
    notation of NormalPriorConfig.axes.
    """

    input_size: tuple | None = None  # (height, width) of the network input; None: the image's own size
    resize: str = "stretch"  # "stretch" | "fit" (only with input_size)
    pad_multiple: int = 1  # pad height and width up to a multiple of this
    pad_rgb: tuple = (0.0, 0.0, 0.0)  # padding colour, RGB in [0, 1], before the normalisation
    channel_order: str = "rgb"  # "rgb" | "bgr"
    scale: float = 1.0  # the [0, 1] image is multiplied by this, then (x - mean) / std
    mean: tuple = (0.0, 0.0, 0.0)  # per channel of channel_order, in the scaled units
    std: tuple = (1.0, 1.0, 1.0)
    layout: str = "NCHW"  # "NCHW" | "NHWC" of the image input
    intrinsics_input: bool = False  # the model's second input takes the (1, 3, 3) K of its image
    output_index: int = 0  # which of the model's outputs is the normal map
    output_layout: str = "NCHW"  # "NCHW" | "NHWC"; channels 0..2 are the normal, any further ones ignored
    output_range: str = "-1..1"  # "-1..1" or "0..1" (mapped by 2 v - 1)
    axes: str = "opencv"  # the output's axes in ours, as NormalPriorConfig.axes ("+x-y-z", ...)


@dataclass(frozen=True)
class PriorChoiceConfig:
    """Which normal prior a run uses; pipeline.choose_normal_prior decides from these: ``normals``
    (a prior folder, absolute or relative to the scene folder, or "patchmatch": PatchMatch normals
    from the photos even where the scene has its own normal/ folder), else ``model`` (an ONNX
    estimator, fed and read as the run's normal_model section says), else the scene's normal/
    folder, else PatchMatch."""

    normals: str | None = None
    model: str | None = None
    # NORMAL_MODEL_PRESETS name the normal_model section starts from (resolve_run applies it)
    model_preset: str = "generic"
