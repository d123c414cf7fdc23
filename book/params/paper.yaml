# Profile "paper": papermill parameters per notebook (file stem -> {name: value}).
# Every notebook also receives `profile: paper`. Values here override the notebook's
# parameters cell; anything not listed keeps the notebook's default.
notebooks:
  datasets: {}
