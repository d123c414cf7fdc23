# Profile "paper": papermill parameters per notebook (file stem -> {name: value}).
# Every notebook also receives `profile: paper`. Values here override the notebook's
# parameters cell; anything not listed keeps the notebook's default.
render:   # what the synthetic suite renders at this profile (geoloss.profiles.Profile)
  purpose: "a GPU and the real datasets: the thesis' settings"
  frame_scale: 1.0
  min_train: 1
  min_test: 1
  min_sequence: 1
  image_scale: {dslr: 1.0, kinect7scenes: 1.0, kinect_turtlebot: 1.0}
  shadows: true
notebooks:
  2.0-primer: {}   # figures only: the same at every profile
  results: {}      # reads the executed chapters: executed last
  datasets: {}
  2.1-loss-formulations:
    training: thesis       # GoogLeNet PoseNet fine-tuned end to end, Adam 1e-4 (a GPU job; ImageNet weights: $GEOLOSS_GOOGLENET_WEIGHTS)
    scene: 7scenes/chess   # a dataset folder under the data root (geoloss datasets fetch 7scenes chess)
    seeds: [0, 1, 2, 3, 4]
    loss_ids: ["0", "1", "2", "3", "4", "5", "6", "6*", "7", "8", "9"]
    theta_ids: ["6", "9"]
    reduction_ids: ["0", "6"]
    iterations: 30000
  2.2-hyperparameters:
    training: thesis
    scene: 7scenes/chess
    seeds: [0, 1, 2, 3, 4]
    scales: [0.5, 2.0]
    beta_scales: [2.0, 1.0, 0.5, 0.1]
    curve_budgets: [10000, 20000, 60000]
    iterations: 30000
  4.1-refinement:
    # the suite's Chess (refinement renders the scene's model: a real 7Scenes scene has none)
    training: thesis
    iterations: 30000
    max_queries: null
    scan_stations: 6
    scan_face_px: 160
    scan_photo_px: 480
    mesh_depth: 8
    sweep_queries: 100
    sweep_candidates: [8, 16, 32, 64, 128]
    sweep_widths: [160, 320, 640]
    sweep_sample_rounds: 8
  2.3-benchmark:
    scenes: [chess, fire, heads, office, pumpkin, redkitchen, stairs, greatcourt, kingscollege, oldhospital, shopfacade, stmaryschurch, street, uni_office, uni_meeting, uni_kitchen, uni_conference, uni_coffee, uwa_lab_rich]
    other_scenes: null     # every method on every scene
    training: thesis
    seeds: [0, 1, 2]
    iterations: 300000     # the thesis' Experiment 2.3 (2.1's runs are 30 000)
    cost_batch: 75
    cost_batches: [1, 32]
    cost_runs: 20
  0.1-lidar-renders:
    stations: 9
    face_px: 320
    photo_px: 960
    depth: 9
    variants: ["photoreal (the true scene)", "Poisson mesh, scan colours", "Poisson mesh, sparse scan", "Poisson mesh, photo colours", "true surface, scan colours", "Poisson mesh, depth 7"]
    seeds: [0, 1, 2, 3, 4]
    training: thesis
    iterations: 30000
    max_queries: null
  0.2-building-photogrammetry: {frames: 200, camera_scale: 0.25, stride: 5}
  0.3-room-photogrammetry-plain: {frames: 1000, camera_scale: 0.25}
  1.1-room-photogrammetry-rich: {n_sequences: 15, frames: 220, camera_scale: 0.25, stride: 5, matcher: sequential, test_sequences: 5, seeds: [0, 1, 2], iterations: 30000, training: thesis, timing_frames: [100, 250, 500, 1000], timing_scale: 0.25, building_frames: 200, building_stride: 5, photo_frames: 1000}
  scenes: {sfm_frames: 300, sfm_size: 480}   # exhaustive matching: 4x the book's pairs
  # navigation: the thesis' 30 frames/s at the Kinect's 640×480, the network fine-tuned end to end
  0.4-amcl-baseline: {fps: 30.0, camera_scale: 1.0, max_particles: 5000, training: thesis, iterations: 30000, scan_stations: 12, scan_face_px: 160, scan_photo_px: 480, mesh_depth: 9, retrieval_places: 200, fix_every: 30}
  3.1-simple-paths: {fps: 30.0, camera_scale: 1.0, training: thesis, iterations: 30000}
  3.2-compound-paths: {fps: 30.0, camera_scale: 1.0, n_tasks: 50, training: thesis, iterations: 30000}
  3.3-video-to-robot: {n_sequences: 15, frames: 220, camera_scale: 0.25, stride: 5, matcher: sequential, test_sequences: 5, scan_stations: 9, scan_face_px: 320, scan_photo_px: 960, mesh_depth: 9, training: thesis, iterations: 30000, robot_views: 2000, retrieval_places: 120, kinect_scale: 1.0, n_tasks: 50}
  your-own-room: {n_sequences: 15, frames: 220, camera_scale: 0.25, every: 1, training: thesis, iterations: 30000}
