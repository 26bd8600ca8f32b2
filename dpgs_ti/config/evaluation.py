"""The DTU and Tanks and Temples evaluations and the held-out views [eval §1]. DTU lengths are
millimetres, TNT lengths metres."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class DTUEvalConfig:
    """The official DTU Chamfer procedure (jzhangbs/DTUeval-python eval.py defaults) [eval §1.1]."""

    downsample_density: float = 0.2  # mm: mesh sampling spacing and thinning radius [eval §1.1]
    patch_size: float = 60.0  # mm margin around the ObsMask BB (upper side doubled, reference quirk) [eval §1.1]
    max_dist: float = 20.0  # mm: distances >= this are dropped from the means [eval §1.1]
    visualize_threshold: float = 10.0  # mm: colour scale of the error point clouds [eval §1.1]
    mask_margin: int = 10  # the "_10" of ObsMask{scan}_10.mat (MATLAB Margin=10) [eval §1.1]
    seed: int = 0  # the reference shuffles unseeded (runs differ by ~1e-5 mm); we seed for reproducibility
    workers: int = -1  # cKDTree query threads


@dataclass(frozen=True)
class CullConfig:
    """Mesh culling protocols applied before the DTU evaluation [eval §1.3]."""

    fatesgs_disk_radius: int = 24  # skimage binary_dilation(mask, disk(24)) (2DGS/FatesGS) [eval §1.3]
    sparserecon_kernel: int = 11  # cv2.dilate with an 11x11 elliptical kernel (SparseRecon) [eval §1.3]
    sparserecon_min_views: int = 2  # vertex inside the dilated mask in >= 2 of the 3 views [eval §1.3]
    sparserecon_min_faces: int = 500  # components of <= 500 faces are removed (min_len=500, then > 500) [eval §1.3]
    sparserecon_largest_first_scans: tuple = (24, 34, 38, 40, 82, 106, 110, 114, 118)  # [eval §1.3]
    default_protocol: str = "fatesgs"  # used wherever a number is produced without a choice (issue 6)


@dataclass(frozen=True)
class HeldoutConfig:
    """PSNR and SSIM on views not trained on (novel views, what sparse-view papers compare) [issue 15]."""

    # the test views of the DTU sparse-view split (pixelNeRF / RegNeRF: train 25 22 28 40 44 48 0 8 13,
    # 15 views excluded for their background, these 25 tested)
    dtu_test_views: tuple = (1, 2, 9, 10, 11, 12, 14, 15, 23, 24, 26, 27, 29, 30, 31, 32, 33, 34, 35, 41, 42, 43,
                             45, 46, 47)
    count: int = 7  # views evaluated, evenly spaced through the candidates: cheap, at the training resolution
    ssim_sigma: float = 1.5  # 11x11 Gaussian window, sigma 1.5, as the training SSIM (3DGS)


@dataclass(frozen=True)
class TNTConfig:
    """The Tanks and Temples toolbox (F-score at tau, alignment) [eval §1.5]. Lengths in metres."""

    tau: tuple = (("Barn", 0.01), ("Caterpillar", 0.005), ("Church", 0.025), ("Courthouse", 0.025),
                  ("Ignatius", 0.003), ("Meetingroom", 0.01), ("Truck", 0.005))  # per-scene tau [eval §1.5]
    ransac_inlier_distance: float = 0.2  # trajectory RANSAC, point-to-point with scaling [eval §1.5]
    ransac_sample_size: int = 6  # [eval §1.5]
    ransac_iterations: int = 100_000  # [eval §1.5]
    icp_stages: tuple = ((1.0, 80.0, 20), (0.5, 20.0, 20), (0.0, 2.0, 20))  # (voxel/tau, max_corr/tau, iters);
    #   voxel 0 = uniform down-sampling to <= icp_max_points [eval §1.5]
    icp_max_points: int = 4_000_000  # [eval §1.5]
    plot_stretch: float = 5.0  # histogram range = plot_stretch * tau [eval §1.5]
    seed: int = 0

    def tau_of(self, scene: str) -> float:
        table = dict(self.tau)
        if scene not in table:
            raise ValueError(f"no Tanks and Temples tau for scene {scene!r} (known: {', '.join(table)})")
        return table[scene]
