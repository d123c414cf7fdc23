"""The chapter runners: the one library layer the notebooks call (besides :mod:`geoloss.viz` and
:mod:`geoloss.tables`). One module per chapter family; no stage below imports this package.

* :mod:`~geoloss.experiments.data` — the datasets chapter; a chapter's ``scene`` parameter → a
  dataset folder;
* :mod:`~geoloss.experiments.scenes` — the scenes chapter (samples, hard frames, camera paths,
  SIFT, the rich-vs-plain SfM check);
* :mod:`~geoloss.experiments.sfm` — chapters 0.2, 0.3 and 1.1 (photogrammetry experiments);
* :mod:`~geoloss.experiments.runs` — one cached training run, and a grid of them on local
  processes or a Dask cluster;
* :mod:`~geoloss.experiments.regression` — chapters 2.1 and 2.2 (loss studies over seeds);
* :mod:`~geoloss.experiments.benchmark` — Experiment 2.3's grid, scenes × methods × seeds;
* :mod:`~geoloss.experiments.stats` — statistics over seeds: t-intervals, paired comparisons,
  verdicts.
"""
