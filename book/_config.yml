# Jupyter Book 1.x configuration. The chapters are executed beforehand by `geoloss book`
# (papermill, at a profile), so the book build itself never executes code.
title: "geoloss: geometric losses for camera pose regression"
author: the geoloss developers
copyright: "2026"
only_build_toc_files: true
exclude_patterns: ["params/*", "_build", "_vendor", "**.ipynb_checkpoints", "**/.*"]  # .* : temporary files of an interrupted run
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
    # MathJax from the book itself (`geoloss book` copies it into _vendor/mathjax, served as
    # _static/mathjax): no CDN, the math renders offline
    html_static_path: ["_vendor"]
    mathjax_path: "mathjax/tex-chtml.js"
    suppress_warnings: ["mystnb.unknown_mime_type"]
