# Conda environment of the rules that can load a learned model from a local weights file (`snakemake --sdm conda`):
# score (MUSIQ), evaluate (MUSIQ, LPIPS) and dynamic_bank (YOLOv8). The core pins of envs/gsrealblur.yaml but
# torch, which with torchvision takes requirements-extras.txt's tested versions, as do pyiqa, lpips, ultralytics and the
# opencv-python it requires (tests/test_envs.py checks all three files agree). Without weights in the config these
# rules run as in the core env.
name: gsrealblur-learned
channels:
  - conda-forge
  - nodefaults
dependencies:
  - python>=3.11,<3.13
  - pip
  - pip:
      - torch==2.14.1
      - torchvision==0.29.1
      - pyiqa==0.1.16
      - lpips==0.1.4
      - ultralytics==8.4.190
      - opencv-python==4.14.0.94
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
