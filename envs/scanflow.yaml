# The stage environment for `snakemake --sdm conda`; the same pins as pyproject.toml.
channels:
  - conda-forge
  - nodefaults
dependencies:
  - python=3.11
  - pip
  - pip:
      - numpy==2.4.6
      - scipy==1.17.1
      - open3d-cpu==0.20.0
      - opencv-python-headless==5.1.0.95
      - pycolmap==4.2.1
      - laspy==2.7.0
      - lazrs==0.8.2
      - pye57==0.4.19
      - plyfile==1.1.5
      - pyproj==3.7.2
      - pyyaml==6.0.4
      - jsonschema==4.26.0
      - matplotlib==3.11.2
      - bagit==1.9.0
      - snakemake-executor-plugin-slurm==2.8.0
      - threadpoolctl==3.6.0
      - numba==0.68.1
      - py4dgeo==1.2.0
