# Conda environment of the rules that rasterize Gaussians (`snakemake --sdm conda`): train_3dgs, refine_bpr,
# render and pose_benchmark, which use gsplat on a CUDA device (it compiles its kernels on first use: the node
# needs nvcc) and the project's own rasterizer elsewhere. The core pins of envs/gsrealblur.yaml but torch, which
# takes requirements-extras.txt's tested version, as does gsplat (tests/test_envs.py checks the files agree).
name: gsrealblur-gsplat
channels:
  - conda-forge
  - nodefaults
dependencies:
  - python>=3.11,<3.13
  - pip
  - pip:
      - torch==2.14.1
      - gsplat==1.5.3
      - snakemake>=9,<10
      - pycolmap>=4,<5
      - kornia>=0.8
      - opencv-python-headless>=4.8,<5
      - av>=14
      - scikit-image>=0.24
      - numpy>=1.26
      - pandas>=2.2
      - pyarrow>=16
      - pyyaml>=6
      - jsonschema>=4
      - tqdm>=4.66
      - matplotlib>=3.8
      - scipy>=1.11
      - ninja>=1.11
      - pillow-heif>=1.8
      - -e ..
