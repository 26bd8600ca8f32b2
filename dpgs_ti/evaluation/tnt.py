"""Tanks and Temples F-score (the official toolbox's procedure, without open3d) [eval §1.5].

* Crop volume: Open3D's SelectionPolygonVolume JSON (orthogonal_axis, axis_min, axis_max,
  bounding_polygon); a point is kept if its coordinate along the axis is in [axis_min, axis_max] and
  its other two coordinates are inside the polygon (even-odd rule).
* Down-sampling: voxel averages (Open3D voxel_down_sample: grid anchored at min_bound - voxel/2).
* Alignment: a similarity from camera centres (Umeyama inside RANSAC, inlier distance 0.2, 6 samples),
  then three scaled point-to-point ICP stages on cropped, down-sampled clouds:
  (tau, 80 tau, 20 it), (tau/2, 20 tau, 20 it), (uniform <= 4M points, 2 tau, 20 it).
* Score: transform, crop, voxel-average at tau/2, NN distances both ways; precision = share of
  prediction->GT distances < tau, recall = share of GT->prediction distances < tau, F = 2PR/(P+R).
The prediction of a mesh is its vertices plus its face centroids (2DGS).
"""

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from dpgs_ti.config import TNTConfig

AXES = {"X": 0, "Y": 1, "Z": 2}


@dataclass
class CropVolume:
    """orthogonal_axis: 0, 1 or 2; axis_min/axis_max along it; polygon: (K, 3) points (the two other
    coordinates are used)."""

    orthogonal_axis: int
    axis_min: float
    axis_max: float
    polygon: np.ndarray

    @staticmethod
    def read(path) -> "CropVolume":
        path = Path(path)
        data = json.loads(path.read_text())
        for key in ("orthogonal_axis", "axis_min", "axis_max", "bounding_polygon"):
            if key not in data:
                raise ValueError(f"{path}: crop volume has no field {key!r}")
        axis = str(data["orthogonal_axis"]).upper()
        if axis not in AXES:
            raise ValueError(f"{path}: orthogonal_axis is {data['orthogonal_axis']!r}, expected X, Y or Z")
        return CropVolume(AXES[axis], float(data["axis_min"]), float(data["axis_max"]),
                          np.asarray(data["bounding_polygon"], dtype=np.float64).reshape(-1, 3))

    def contains(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) -> (N,) bool."""
        points = np.asarray(points, dtype=np.float64)
        a = points[:, self.orthogonal_axis]
        keep = (a >= self.axis_min) & (a <= self.axis_max)
        u, v = [k for k in range(3) if k != self.orthogonal_axis]
        x, y = points[:, u], points[:, v]
        px, py = self.polygon[:, u], self.polygon[:, v]
        inside = np.zeros(len(points), dtype=bool)
        for i in range(len(px)):
            j = i - 1
            crosses = (py[i] > y) != (py[j] > y)
            with np.errstate(divide="ignore", invalid="ignore"):
                x_cross = (px[j] - px[i]) * (y - py[i]) / (py[j] - py[i]) + px[i]
            inside ^= crosses & (x < x_cross)
        return keep & inside


def mesh_points(mesh: trimesh.Trimesh) -> np.ndarray:
    """The prediction cloud of a mesh: vertices plus face centroids (2DGS)."""
    return np.concatenate([np.asarray(mesh.vertices), np.asarray(mesh.triangles_center)], axis=0)


def voxel_down_sample(points: np.ndarray, voxel: float) -> np.ndarray:
    """The average of the points in each voxel (Open3D voxel_down_sample)."""
    if len(points) == 0:
        return points
    index = np.floor((points - (points.min(axis=0) - 0.5 * voxel)) / voxel).astype(np.int64)
    _, inverse, counts = np.unique(index, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    sums = np.zeros((len(counts), 3))
    np.add.at(sums, inverse, points)
    return sums / counts[:, None]


def uniform_down_sample(points: np.ndarray, max_points: int) -> np.ndarray:
    """Every k-th point, k = round(N / max_points), when there are more than max_points (toolbox)."""
    if len(points) <= max_points:
        return points
    return points[:: int(round(len(points) / max_points))]


def apply(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ T[:3, :3].T + T[:3, 3]


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = True) -> np.ndarray:
    """The 4x4 similarity T minimising sum |T src - dst|^2 (Umeyama 1991). src, dst: (..., N, 3),
    batched over leading axes."""
    mu_s, mu_d = src.mean(axis=-2, keepdims=True), dst.mean(axis=-2, keepdims=True)
    xs, xd = src - mu_s, dst - mu_d
    cov = np.swapaxes(xd, -1, -2) @ xs / src.shape[-2]
    U, S, Vt = np.linalg.svd(cov)
    D = np.ones(S.shape)
    D[..., 2] = np.sign(np.linalg.det(U) * np.linalg.det(Vt))
    R = U @ (D[..., :, None] * Vt)
    var = (xs**2).sum(axis=(-1, -2)) / src.shape[-2]
    scale = (S * D).sum(axis=-1) / var if with_scale else np.ones(var.shape)
    T = np.zeros(src.shape[:-2] + (4, 4))
    T[..., :3, :3] = scale[..., None, None] * R
    T[..., :3, 3] = mu_d[..., 0, :] - np.einsum("...ij,...j->...i", T[..., :3, :3], mu_s[..., 0, :])
    T[..., 3, 3] = 1.0
    return T


def ransac_similarity(src: np.ndarray, dst: np.ndarray, cfg: TNTConfig = TNTConfig(),
                      batch: int = 2000) -> np.ndarray:
    """RANSAC over one-to-one correspondences src[i] <-> dst[i]: Umeyama on random 6-point samples,
    the transform with the most inliers (distance < inlier distance) wins, ties by lower inlier RMSE
    (Open3D registration_ransac_based_on_correspondence)."""
    src, dst = np.asarray(src, dtype=np.float64), np.asarray(dst, dtype=np.float64)
    if len(src) != len(dst) or len(src) < 3:
        raise ValueError(f"ransac_similarity: need >= 3 one-to-one correspondences, got {len(src)} and {len(dst)}")
    rng = np.random.default_rng(cfg.seed)
    k = min(cfg.ransac_sample_size, len(src))
    best, best_key = np.eye(4), (-1, 0.0)
    for start in range(0, cfg.ransac_iterations, batch):
        n = min(batch, cfg.ransac_iterations - start)
        picks = np.argsort(rng.random((n, len(src))), axis=1)[:, :k]
        T = umeyama(src[picks], dst[picks])
        moved = np.einsum("bij,nj->bni", T[:, :3, :3], src) + T[:, None, :3, 3]
        d2 = ((moved - dst[None]) ** 2).sum(-1)
        inlier = d2 < cfg.ransac_inlier_distance**2
        count = inlier.sum(1)
        rmse = np.sqrt((d2 * inlier).sum(1) / np.maximum(count, 1))
        i = np.lexsort((rmse, -count))[0]
        if (count[i], -rmse[i]) > best_key:
            best, best_key = T[i], (int(count[i]), -float(rmse[i]))
    return best


def icp_scaled(src: np.ndarray, dst: np.ndarray, max_distance: float, iterations: int,
               init: np.ndarray = np.eye(4), relative_change: float = 1e-6) -> np.ndarray:
    """Point-to-point ICP with scale (Open3D registration_icp with TransformationEstimationPointToPoint(True)):
    nearest neighbours within max_distance, Umeyama on them, stop when fitness and RMSE change < 1e-6."""
    tree = cKDTree(dst)
    T = np.array(init, dtype=np.float64)

    def match(points):
        d, j = tree.query(points, k=1, distance_upper_bound=max_distance, workers=-1)
        ok = np.isfinite(d)
        return ok, j, (ok.mean() if len(points) else 0.0), (np.sqrt((d[ok] ** 2).mean()) if ok.any() else 0.0)

    moved = apply(T, src)
    ok, j, fitness, rmse = match(moved)
    for _ in range(iterations):
        if ok.sum() < 3:
            break
        update = umeyama(moved[ok], dst[j[ok]])
        T = update @ T
        moved = apply(T, src)
        previous = (fitness, rmse)
        ok, j, fitness, rmse = match(moved)
        if abs(previous[0] - fitness) < relative_change and abs(previous[1] - rmse) < relative_change:
            break
    return T


def _crop(points, crop: CropVolume | None):
    return points if crop is None else points[crop.contains(points)]


def align(pred: np.ndarray, gt: np.ndarray, tau: float, crop: CropVolume | None = None,
          cam_pred: np.ndarray | None = None, cam_gt: np.ndarray | None = None, cfg: TNTConfig = TNTConfig(),
          init: np.ndarray | None = None) -> np.ndarray:
    """The toolbox's alignment of the prediction to the GT: RANSAC similarity on the camera centres
    (cam_pred[i] <-> cam_gt[i], GT centres already in the GT frame), or ``init`` when given, then the
    three ICP stages."""
    if init is not None:
        T = np.asarray(init, dtype=np.float64)
    else:
        T = np.eye(4) if cam_pred is None else ransac_similarity(cam_pred, cam_gt, cfg)
    gt_cropped = _crop(gt, crop)
    for voxel_over_tau, distance_over_tau, iterations in cfg.icp_stages:
        src = _crop(apply(T, pred), crop)
        if voxel_over_tau > 0:
            src, dst = voxel_down_sample(src, voxel_over_tau * tau), voxel_down_sample(gt_cropped, voxel_over_tau * tau)
        else:
            src, dst = uniform_down_sample(src, cfg.icp_max_points), uniform_down_sample(gt_cropped, cfg.icp_max_points)
        T = icp_scaled(src, dst, distance_over_tau * tau, iterations) @ T
    return T


def fscore(pred: np.ndarray, gt: np.ndarray, tau: float, transform: np.ndarray = np.eye(4),
           crop: CropVolume | None = None) -> dict:
    """Precision, recall and F-score at tau (EvaluateHisto): pred is transformed, both are cropped
    and voxel-averaged at tau/2. Returns also the distances (keys starting with '_')."""
    s = voxel_down_sample(_crop(apply(transform, pred), crop), tau / 2)
    t = voxel_down_sample(_crop(gt, crop), tau / 2)
    if len(s) == 0 or len(t) == 0:
        raise ValueError(f"fscore: nothing left after cropping ({len(s)} predicted, {len(t)} GT points)")
    d_pred = cKDTree(t).query(s, k=1, workers=-1)[0]
    d_gt = cKDTree(s).query(t, k=1, workers=-1)[0]
    precision, recall = float((d_pred < tau).mean()), float((d_gt < tau).mean())
    f = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return {"precision": precision, "recall": recall, "fscore": f, "tau": tau,
            "n_pred": int(len(s)), "n_gt": int(len(t)), "_d_pred": d_pred, "_d_gt": d_gt}


def read_trajectory_log(path) -> np.ndarray:
    """A TNT .log trajectory: per camera a line 'id id id' and four lines of a 4x4 camera-to-world
    matrix. Returns (N, 4, 4)."""
    path = Path(path)
    rows = [line.split() for line in path.read_text().splitlines() if line.strip()]
    if len(rows) % 5 != 0:
        raise ValueError(f"{path}: {len(rows)} non-empty lines; a .log has 5 per camera")
    try:
        mats = [np.array([[float(x) for x in rows[i + k]] for k in range(1, 5)]) for i in range(0, len(rows), 5)]
    except ValueError as e:
        raise ValueError(f"{path}: not a trajectory log ({e})") from None
    return np.stack(mats)


def evaluate_tnt(mesh_or_points, gt_points: np.ndarray, scene: str | None = None, tau: float | None = None,
                 crop: CropVolume | None = None, trajectory_pred: np.ndarray | None = None,
                 trajectory_gt: np.ndarray | None = None, gt_trans: np.ndarray = np.eye(4),
                 align_to_gt: bool = True, cfg: TNTConfig = TNTConfig()) -> dict:
    """Tanks and Temples precision / recall / F-score of a reconstruction (metres).

    mesh_or_points: trimesh.Trimesh (vertices + face centroids are used) or (N, 3) points, in the
    frame of trajectory_pred. gt_points: (M, 3) GT laser points. tau: threshold, else the scene's.
    trajectory_pred / trajectory_gt: (K, 4, 4) camera-to-world poses (one-to-one), the GT one in the
    COLMAP frame that gt_trans (4x4) maps to the GT frame. Without trajectories the alignment starts
    from the identity. align_to_gt=False scores the prediction as given.
    Returns {"precision", "recall", "fscore", "tau", "transformation" (4x4 list), point counts}, and
    with the alignment "trajectory_only" (precision, recall, fscore at the camera-centre similarity
    alone, before ICP) and "icp_scale" (the scale ICP applied on top of it: far from 1 means ICP
    shrank or grew the prediction, e.g. onto a poor reconstruction, rather than refining it).
    """
    tau = cfg.tau_of(scene) if tau is None else float(tau)
    pred = mesh_points(mesh_or_points) if isinstance(mesh_or_points, trimesh.Trimesh) else np.asarray(mesh_or_points, float)
    T = T_trajectory = np.eye(4)
    if align_to_gt:
        if trajectory_pred is not None:
            if trajectory_gt is None or len(trajectory_gt) != len(trajectory_pred):
                raise ValueError("evaluate_tnt: trajectory_gt must give one pose per predicted pose")
            cam_pred = np.asarray(trajectory_pred)[:, :3, 3]
            cam_gt = apply(np.asarray(gt_trans), np.asarray(trajectory_gt)[:, :3, 3])
            T_trajectory = ransac_similarity(cam_pred, cam_gt, cfg)
        T = align(pred, gt_points, tau, crop, cfg=cfg, init=T_trajectory)
    result = fscore(pred, gt_points, tau, T, crop)
    metrics = {k: v for k, v in result.items() if not k.startswith("_")}
    if align_to_gt:
        try:
            before = fscore(pred, gt_points, tau, T_trajectory, crop)
            metrics["trajectory_only"] = {k: before[k] for k in ("precision", "recall", "fscore")}
        except ValueError as err:  # nothing inside the crop before ICP: say so instead of a number
            metrics["trajectory_only"] = {"error": str(err)}
        metrics["icp_scale"] = float(np.cbrt(np.linalg.det(T[:3, :3]) / np.linalg.det(T_trajectory[:3, :3])))
    metrics.update({"scene": scene, "transformation": T.tolist()})
    return metrics


def load_tnt_gt(gt_dir, scene: str) -> dict:
    """<S>.ply, <S>.json, <S>_trans.txt and <S>_COLMAP_SfM.log from a TNT evaluation folder."""
    paths = tnt_files(gt_dir, scene)
    for what, path in paths.items():
        if not path.is_file():
            raise FileNotFoundError(f"Tanks and Temples ground truth for {scene}: missing {what} file {path}")
    return {"points": np.asarray(trimesh.load(paths["points"], process=False).vertices, dtype=np.float64),
            "crop": CropVolume.read(paths["crop"]), "trans": np.loadtxt(paths["trans"]).reshape(4, 4),
            "trajectory": read_trajectory_log(paths["log"])}


# -- where a scene's ground truth is, its name and its tau ---------------------------------------
SCENE_JSON = "scene.json"  # a scene's description; the synthetic TNT scene states tnt_name and tau in it
TAU_SOURCES = "--tau, the known Tanks and Temples table, or a scene.json beside the ground truth stating \"tau\""


@dataclass(frozen=True)
class TntGroundTruth:
    """Where one scene's TNT evaluation files are: gt_dir holds <scene>.ply, <scene>.json, <scene>_trans.txt
    and <scene>_COLMAP_SfM.log; tau (metres) and where it came from ("--tau", "table", "scene.json")."""

    gt_dir: Path
    scene: str
    tau: float
    tau_source: str


def tnt_scene_name(folder) -> str:
    """The TNT file stem of a scene folder: scene.json's "tnt_name" when it states one, else the
    folder's name (an official TNT folder Barn/ holds Barn.ply)."""
    folder = Path(folder)
    info = _scene_json(folder)
    return str(info["tnt_name"]) if info.get("tnt_name") else folder.resolve().name


def _scene_json(folder: Path) -> dict:
    path = folder / SCENE_JSON
    if not path.is_file():
        return {}
    try:
        info = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not valid JSON ({err})") from None
    return info if isinstance(info, dict) else {}


def scene_tau(scene: str, gt_dir, tau: float | None = None, cfg: TNTConfig = TNTConfig()) -> tuple[float, str]:
    """(tau in metres, its source): ``tau`` when given, else the toolbox's table, else the "tau" of
    gt_dir/scene.json. ValueError naming the three ways when none applies."""
    if tau is not None:
        if not float(tau) > 0:
            raise ValueError(f"tau must be a positive length in metres, got {tau}")
        return float(tau), "--tau"
    table = dict(cfg.tau)
    if scene in table:
        return float(table[scene]), "table"
    stated = _scene_json(Path(gt_dir)).get("tau")
    if stated is not None:
        if not isinstance(stated, (int, float)) or not stated > 0:
            raise ValueError(f"{Path(gt_dir) / SCENE_JSON}: \"tau\" must be a positive number of metres, got {stated!r}")
        return float(stated), SCENE_JSON
    raise ValueError(f"no Tanks and Temples tau for scene {scene!r}: give it by {TAU_SOURCES} "
                     f"(known scenes: {', '.join(table)})")


def tnt_files(gt_dir, scene: str) -> dict:
    """{what: path} of the four evaluation files load_tnt_gt reads."""
    gt_dir = Path(gt_dir)
    return {"points": gt_dir / f"{scene}.ply", "crop": gt_dir / f"{scene}.json",
            "trans": gt_dir / f"{scene}_trans.txt", "log": gt_dir / f"{scene}_COLMAP_SfM.log"}


def find_tnt_ground_truth(scene_folder, gt_dir=None, scene: str | None = None, tau: float | None = None,
                          cfg: TNTConfig = TNTConfig()) -> TntGroundTruth | None:
    """The TNT ground truth of a COLMAP scene folder: in gt_dir when given (an error names the missing
    files), else in the scene folder itself or beside it (its parent folder); None when neither has
    it. scene: the file stem, default tnt_scene_name(scene_folder); tau: see scene_tau (checked here,
    so that a run fails before training; cfg: its tau table)."""
    scene = scene or tnt_scene_name(scene_folder)
    candidates = [Path(gt_dir)] if gt_dir is not None else [Path(scene_folder), Path(scene_folder).resolve().parent]
    for folder in candidates:
        if all(p.is_file() for p in tnt_files(folder, scene).values()):
            value, source = scene_tau(scene, folder, tau, cfg)
            return TntGroundTruth(folder, scene, value, source)
    if gt_dir is not None:
        missing = [str(p) for p in tnt_files(gt_dir, scene).values() if not p.is_file()]
        raise FileNotFoundError(f"Tanks and Temples ground truth for {scene} in {gt_dir}: missing {', '.join(missing)}")
    return None


def evaluate_tnt_mesh(mesh: trimesh.Trimesh, source: TntGroundTruth, trajectory_pred: np.ndarray | None = None,
                      align_to_gt: bool = True, cfg: TNTConfig = TNTConfig()) -> dict:
    """evaluate_tnt of a mesh in the COLMAP frame against ``source``; trajectory_pred: the
    reconstruction's (K, 4, 4) camera-to-world poses, default the GT COLMAP log (a reconstruction from
    the given poses). Adds "kind": "tnt", "gt_dir", "tau_source" and "alignment" (what aligned it)."""
    gt = load_tnt_gt(source.gt_dir, source.scene)
    given = trajectory_pred is not None
    pred_log = trajectory_pred if given else gt["trajectory"]
    metrics = evaluate_tnt(mesh, gt["points"], scene=source.scene, tau=source.tau, crop=gt["crop"],
                           trajectory_pred=pred_log, trajectory_gt=gt["trajectory"], gt_trans=gt["trans"],
                           align_to_gt=align_to_gt, cfg=cfg)
    alignment = ("none (scored as given)" if not align_to_gt else
                 f"RANSAC similarity of the {'given' if given else 'GT COLMAP'} trajectory's camera centres to "
                 f"the GT ones after {source.scene}_trans.txt, then {len(cfg.icp_stages)} scaled ICP stages")
    return {"kind": "tnt", **metrics, "gt_dir": str(source.gt_dir), "tau_source": source.tau_source,
            "alignment": alignment}


def summary_line(metrics: dict) -> str:
    """One line of text for an evaluate_tnt_mesh result."""
    return (f"TNT {metrics['scene']} (tau {metrics['tau']:g} m, from {metrics['tau_source']}): precision "
            f"{metrics['precision']:.4f}, recall {metrics['recall']:.4f}, F-score {metrics['fscore']:.4f}")
