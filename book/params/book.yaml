# Profile "book": papermill parameters per notebook (file stem -> {name: value}).
# Every notebook also receives `profile: book`. Values here override the notebook's
# parameters cell; anything not listed keeps the notebook's default.
notebooks:
  datasets: {}
  2.1-loss-formulations:
    seeds: [0, 1, 2]
    loss_ids: ["0", "1", "2", "3", "4", "5", "6", "6*", "7", "8", "9"]
    theta_ids: ["6", "9"]
    reduction_ids: ["0", "6"]
    iterations: 200
    lr: 0.001
  2.2-hyperparameters:
    seeds: [0, 1, 2]
    scales: [0.5, 2.0]
    iterations: 200
    lr: 0.001
