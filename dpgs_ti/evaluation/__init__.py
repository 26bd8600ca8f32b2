"""Evaluations of extracted meshes: DTU Chamfer (dtu.py, culling.py) and Tanks and Temples F1 (tnt.py)."""
