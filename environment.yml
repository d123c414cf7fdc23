# conda users: `conda env create -f environment.yml && conda activate geoloss`
# (the same pins as requirements.txt; pip installs the packages conda-forge lacks or pins differ)
name: geoloss
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  - pip:
      - -r requirements.txt
      - -c constraints.txt
      - -e .
