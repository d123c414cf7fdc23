# Profile "paper": papermill parameters per notebook (file stem -> {name: value}).
# Every notebook also receives `profile: paper`. Values here override the notebook's
# parameters cell; anything not listed keeps the notebook's default.
notebooks:
  datasets: {}
  2.1-loss-formulations:
    scene: 7scenes/chess   # a dataset folder under the data root (geoloss datasets fetch 7scenes chess)
    seeds: [0, 1, 2, 3, 4]
    loss_ids: ["0", "1", "2", "3", "4", "5", "6", "6*", "7", "8", "9"]
    theta_ids: ["6", "9"]
    reduction_ids: ["0", "6"]
    iterations: 30000
    lr: 0.0001
  2.2-hyperparameters:
    scene: 7scenes/chess
    seeds: [0, 1, 2, 3, 4]
    scales: [0.5, 2.0]
    iterations: 30000
    lr: 0.0001
