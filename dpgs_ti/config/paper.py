"""The paper's published numbers."""

# The paper's published numbers: mean DTU Chamfer distance (mm) over its 15 scans with 3 small-overlap
# views. The benchmark report prints them beside ours as a labelled reference column, never a target.
PAPER_ABLATION_CD = {"rgb": 2.79, "normal": 2.28, "decay": 1.55, "dp": 1.13, "ds": 1.38,  # benchmark method
                     "full": 1.02}  # names of the Table 4 rows [paper Table 4; method §0]
PAPER_PROPAGATION_CD = {4: 1.126, 6: 1.069, 8: 1.052, 10: 1.021, 12: 1.063, 14: 1.027, 16: 1.019, 18: 1.056,
                        20: 1.032}  # propagation iterations t -> CD [paper Table 5; method §0]
PAPER_PRIOR_CD = {"Omnidata": 1.14, "Metric3Dv2": 1.02, "StableNormal": 1.05}  # normal prior [paper Table 6]
PAPER_INIT_CD = {"colmap": 1.02, "mast3r": 0.85}  # "Ours" (COLMAP cloud) / "Ours#" (MASt3R) [paper Table 1; method §0]
PAPER_PGSR_CD = 2.38  # PGSR, the dense-view method, on the same 3 views [paper Table 1; method §0]
PAPER_TNT_F1 = {5: 0.081, 10: 0.173, 20: 0.293}  # views -> mean F1 on TNT Barn, Caterpillar, Ignatius, Truck with a
#                                                 MASt3R initialisation [paper Table 2; method §0]
PAPER_EFFICIENCY = {"gpu": "RTX3090", "gpu_memory_gb": 3.0, "training_min": 10.0}  # [paper Table 3]
