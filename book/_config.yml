# Jupyter Book 1.x configuration. The chapters are executed beforehand by `geoloss book`
# (papermill, at a profile), so the book build itself never executes code.
title: "geoloss: geometric losses for camera pose regression"
author: the geoloss developers
copyright: "2026"
only_build_toc_files: true
exclude_patterns: ["params/*", "_build", "**.ipynb_checkpoints", "**/.*"]  # .* : temporary files of an interrupted run
execute:
  execute_notebooks: "off"
html:
  use_repository_button: false
  use_issues_button: false
  home_page_in_navbar: true
parse:
  myst_enable_extensions: [dollarmath, amsmath, colon_fence]
sphinx:
  config:
    html_show_sourcelink: false
    suppress_warnings: ["mystnb.unknown_mime_type"]
