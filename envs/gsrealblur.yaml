# Conda environment for `snakemake --use-conda`; mirrors pyproject.toml's dependencies.
name: gsrealblur
channels:
  - conda-forge
  - nodefaults
dependencies:
  - python>=3.11,<3.13
  - pip
  - pip:
      # CPU wheel pinned: a bare `torch` pulls a multi-GB CUDA build.
      - --extra-index-url https://download.pytorch.org/whl/cpu
      - torch==2.13.0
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
      - pillow-heif>=1.8  # HEIC image folders (the heic extra)
      - -e ..
