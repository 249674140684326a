"""Blur-aware Pose Refinement (BPR): blur-kernel estimation, its centroid, and the pose-refinement loop."""
