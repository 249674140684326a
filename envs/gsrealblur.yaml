# Conda environment of every rule that needs no learned model and no CUDA kernels (`snakemake --sdm conda`).
# Its pins are pyproject.toml's [project] dependencies and its `heic` extra, one for one (tests/test_envs.py);
# the project itself is installed from this clone (`-e ..`: pip runs beside this file).
name: gsrealblur
channels:
  - conda-forge
  - nodefaults
dependencies:
  - python>=3.11,<3.13
  - pip
  - pip:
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
      - ninja>=1.11
      - pillow-heif>=1.8
      - -e ..
