"""Structure-from-motion with pycolmap: GLOMAP / incremental mapping of the sharp frames, undistortion,
and registration of the blurry frames into the fixed sharp model."""
