"""dpgs-ti: sparse-view surface reconstruction with planar 3D Gaussian Splatting in Taichi."""
