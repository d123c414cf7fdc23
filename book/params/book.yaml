# Profile "book": papermill parameters per notebook (file stem -> {name: value}).
# Every notebook also receives `profile: book`. Values here override the notebook's
# parameters cell; anything not listed keeps the notebook's default.
notebooks:
  datasets: {}
