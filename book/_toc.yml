# Book order. Each chapters/<name> is notebooks/<name>.ipynb executed by `geoloss book`.
format: jb-book
root: intro
parts:
  - caption: Data
    chapters:
      - file: chapters/datasets
