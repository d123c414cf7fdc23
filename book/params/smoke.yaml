# Profile "smoke": papermill parameters per notebook (file stem -> {name: value}).
# Every notebook also receives `profile: smoke`. Values here override the notebook's
# parameters cell; anything not listed keeps the notebook's default.
notebooks:
  datasets: {}
