# Conda route. The pip section pins exactly what requirements.txt pins (keep them in sync).
name: pivot_r
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  - pip:
      - -r requirements.txt
      - -e .
