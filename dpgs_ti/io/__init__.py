"""Files: Gaussians as 3DGS-layout PLY (ply.py) and training checkpoints (checkpoint.py)."""
