# Book order. Each chapters/<name> is notebooks/<name>.ipynb executed by `geoloss book`.
format: jb-book
root: intro
parts:
  - caption: Data
    chapters:
      - file: chapters/datasets
      - file: chapters/scenes
  - caption: Photogrammetry
    chapters:
      - file: chapters/0.1-lidar-renders
      - file: chapters/0.2-building-photogrammetry
      - file: chapters/0.3-room-photogrammetry-plain
      - file: chapters/1.1-room-photogrammetry-rich
  - caption: Pose regression
    chapters:
      - file: chapters/2.0-primer
      - file: chapters/2.1-loss-formulations
      - file: chapters/2.2-hyperparameters
      - file: chapters/2.3-benchmark
      - file: chapters/4.1-refinement
  - caption: Navigation
    chapters:
      - file: chapters/0.4-amcl-baseline
      - file: chapters/3.1-simple-paths
      - file: chapters/3.2-compound-paths
      - file: chapters/3.3-video-to-robot
  - caption: Your own room
    chapters:
      - file: chapters/your-own-room
  - caption: Results
    chapters:
      - file: chapters/results
